r"""Fault injection for the DPI-Mapping streams: a frozen :class:`FaultConfig` and a
seeded :class:`FaultInjector` whose filters a caller applies to its beacon and VD streams.

Faults (each off by default):

- **Packet loss** ``packet_loss``: every beacon is lost independently with this probability.
- **Burst loss** ``burst``: a :class:`GilbertElliott` two-state chain per sender (Gilbert 1960,
  Elliott 1963): per packet the link moves good → bad with ``p_good_to_bad`` and bad → good with
  ``p_bad_to_good``; a packet is lost with ``loss_good`` / ``loss_bad`` in the state. Stationary
  bad share ``π_B = p_gb / (p_gb + p_bg)``, mean loss ``π_G h_G + π_B h_B``, mean burst (bad
  sojourn) ``1 / p_bg`` packets. :meth:`GilbertElliott.from_loss` picks the chain for a mean
  loss and burst length (h_G = 0, h_B = 1, the "simple Gilbert" model).
- **Detector misses** ``detector_miss``: every VD P-ID is dropped with this probability.
- **Sensor dropout** ``sensor_dropouts``: :class:`Span` s during which every VD P-ID of the
  named source (``"camera"``, ``"radar"``; ``None`` = all) is dropped.
- **GNSS outage** ``gnss_outages``: spans per sender D-ID (``None`` = all). Mode ``"drop"``:
  no fix, no beacon. Mode ``"hold"``: the beacon carries the last fix before the outage,
  dead-reckoned with its velocity, covariance grown by ``τ² C_v + (½ a τ²)² I`` with
  ``hold_accel`` (3 m/s², the synthetic swarm's ``a_max``; an assumption).
- **Clock offset** ``clock_offsets``: ``(d_id, offset [s])`` (d_id None: every sender without
  an entry of its own); the sender's time stamps are shifted by its offset. A receiver must not
  hand the mapper a beacon from the future (the mapper rejects the whole step with
  ``InputError``): :meth:`FaultInjector.beacons` clamps a stamp at most ``future_tolerance``
  ahead of the receiver's time to that time (counted ``clamped``; 0.5 s, an assumption: half a
  beacon period) and drops one further ahead (``future``).
- **Sudden manoeuvre** ``manoeuvres``: :class:`Manoeuvre` ``(d_id, t, delta_v, duration)``, a
  step change of a vehicle's velocity (for ``duration`` s, or for good when None);
  :meth:`FaultConfig.manoeuvres_due` lists those due in an interval and the caller applies them
  to its truth (e.g. ``swarm.vel``); :meth:`Manoeuvre.offset` gives the displacement it has
  caused by a time (for precomputed paths).

Where a stream has many receivers (the swarm study), :meth:`FaultInjector.link_lost` draws the
packet and burst loss per (sender, receiver) link, one Gilbert–Elliott chain per link, vectorised
over the receivers of one broadcast; :meth:`FaultInjector.sender_fix` applies the sender-side
faults (GNSS outage, clock offset) to one fix before it is sent, and
:meth:`FaultInjector.at_receiver` the future-stamp rule at a receiver.

``active``: spans during which the random faults (packet loss, burst loss, detector misses)
apply; empty = always. Every draw comes from the injector's own ``numpy.random.Generator``, so
the faulted and the clean stream share the simulation's draws (a paired comparison).

:func:`testbed.experiments.fault_recovery.recovery_study` measures how mapping recovers from
them on the synthetic swarm.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Sequence

import numpy as np

from testbed.errors import ConfigError


def _prob(name: str, p: float) -> None:
    if not (math.isfinite(p) and 0 <= p <= 1):
        raise ConfigError(f"faults: {name} must be a probability in [0, 1], got {p!r}")


@dataclasses.dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst-loss chain (module docstring). Probabilities per packet."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            _prob(f.name, getattr(self, f.name))
        if self.p_good_to_bad + self.p_bad_to_good == 0:
            raise ConfigError("faults: Gilbert–Elliott chain never changes state")

    @property
    def bad_share(self) -> float:
        """Stationary probability of the bad state."""
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @property
    def mean_loss(self) -> float:
        """Stationary packet loss probability."""
        b = self.bad_share
        return (1 - b) * self.loss_good + b * self.loss_bad

    @property
    def mean_burst(self) -> float:
        """Mean sojourn in the bad state [packets]."""
        return math.inf if self.p_bad_to_good == 0 else 1 / self.p_bad_to_good

    @classmethod
    def from_loss(cls, mean_loss: float, mean_burst: float) -> GilbertElliott:
        """Simple Gilbert chain (h_G = 0, h_B = 1) with the given mean loss in [0, 1) and mean
        burst length ≥ 1 [packets]: p_bg = 1/burst, p_gb = loss·p_bg / (1 − loss)."""
        _prob("mean_loss", mean_loss)
        if mean_loss >= 1 or not mean_burst >= 1:
            raise ConfigError("faults: need mean_loss < 1 and mean_burst >= 1")
        p_bg = 1 / mean_burst
        return cls(min(mean_loss * p_bg / (1 - mean_loss), 1.0), p_bg)


@dataclasses.dataclass(frozen=True)
class Span:
    """``[start, end)`` [s] for ``target`` (a D-ID or a VD source name; None = all)."""

    start: float
    end: float
    target: str | None = None

    def __post_init__(self):
        if not (math.isfinite(self.start) and math.isfinite(self.end) and self.start < self.end):
            raise ConfigError(f"faults: span needs finite start < end, got "
                              f"[{self.start}, {self.end})")

    def covers(self, t: float, target: str | None = None) -> bool:
        return self.start <= t < self.end and (self.target is None or self.target == target)


@dataclasses.dataclass(frozen=True)
class Manoeuvre:
    """At time ``t`` [s] vehicle ``d_id``'s velocity changes by ``delta_v`` (3,) [m/s], for
    ``duration`` [s] (None: for good)."""

    d_id: str
    t: float
    delta_v: tuple[float, float, float]
    duration: float | None = None

    def __post_init__(self):
        if len(self.delta_v) != 3 or not all(math.isfinite(v) for v in (self.t, *self.delta_v)):
            raise ConfigError(f"faults: manoeuvre of {self.d_id!r} needs finite t and 3 "
                              "velocity components")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            raise ConfigError(f"faults: manoeuvre of {self.d_id!r} needs a duration > 0 s "
                              f"or none, got {self.duration!r}")

    def offset(self, t: np.ndarray) -> np.ndarray:
        """Displacement (k, 3) [m] the manoeuvre has added by times ``t`` (k,) [s]:
        ``clip(t − t_m, 0, duration) · delta_v``."""
        hi = math.inf if self.duration is None else self.duration
        tau = np.clip(np.asarray(t, float) - self.t, 0.0, hi)
        return tau[:, None] * np.asarray(self.delta_v, float)[None, :]

    def active(self, t: np.ndarray) -> np.ndarray:
        """(k,) bool: whether the velocity step applies at times ``t`` (k,) [s]."""
        t = np.asarray(t, float)
        hi = math.inf if self.duration is None else self.t + self.duration
        return (t >= self.t) & (t < hi)


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """Fault model parameters (module docstring); all off by default."""

    packet_loss: float = 0.0
    burst: GilbertElliott | None = None
    detector_miss: float = 0.0
    active: tuple[Span, ...] = ()
    sensor_dropouts: tuple[Span, ...] = ()
    gnss_outages: tuple[Span, ...] = ()
    gnss_outage_mode: str = "drop"
    hold_accel: float = 3.0
    clock_offsets: tuple[tuple[str | None, float], ...] = ()
    future_tolerance: float = 0.5
    manoeuvres: tuple[Manoeuvre, ...] = ()

    def __post_init__(self):
        _prob("packet_loss", self.packet_loss)
        _prob("detector_miss", self.detector_miss)
        if self.gnss_outage_mode not in ("drop", "hold"):
            raise ConfigError(f"faults: gnss_outage_mode 'drop' or 'hold', not "
                              f"{self.gnss_outage_mode!r}")
        if not (math.isfinite(self.hold_accel) and self.hold_accel >= 0):
            raise ConfigError("faults: hold_accel must be >= 0")
        if not (math.isfinite(self.future_tolerance) and self.future_tolerance >= 0):
            raise ConfigError("faults: future_tolerance must be >= 0")
        for d, off in self.clock_offsets:
            if not math.isfinite(off):
                raise ConfigError(f"faults: clock offset of {d!r} must be finite")

    def is_active(self, t: float) -> bool:
        """Whether the random faults apply at ``t`` [s]."""
        return not self.active or any(s.covers(t) for s in self.active)

    def manoeuvres_due(self, t_prev: float, t: float) -> list[Manoeuvre]:
        """Manoeuvres with ``t_prev < m.t <= t``."""
        return [m for m in self.manoeuvres if t_prev < m.t <= t]


class FaultInjector:
    """Applies a :class:`FaultConfig` to streams; draws from ``rng``. :attr:`counters` counts
    what each fault removed or changed."""

    def __init__(self, config: FaultConfig, rng: np.random.Generator):
        self.c, self.rng = config, rng
        self._bad: dict[str, bool] = {}
        self._last_fix: dict[str, object] = {}
        self._offsets = dict(config.clock_offsets)
        self._links: dict[str, np.ndarray] = {}  # per sender: GE state per receiver (−1: new)
        self.counters = {"lost": 0, "burst_lost": 0, "gnss_dropped": 0, "gnss_held": 0,
                         "future": 0, "clamped": 0, "missed": 0, "sensor_dropped": 0}

    def _burst_lost(self, sender: str) -> bool:
        ge = self.c.burst
        bad = self._bad.get(sender, bool(self.rng.uniform() < ge.bad_share))
        bad = (self.rng.uniform() >= ge.p_bad_to_good) if bad else \
            (self.rng.uniform() < ge.p_good_to_bad)
        self._bad[sender] = bad
        return bool(self.rng.uniform() < (ge.loss_bad if bad else ge.loss_good))

    def beacons(self, t: float, beacons: Sequence) -> list:
        """The beacons (records with ``d_id``, ``t``, ``position``, ``position_cov``, optional
        ``velocity``, ``velocity_cov``) that reach a receiver at time ``t`` [s]."""
        c, out = self.c, []
        active = c.is_active(t)
        for b in beacons:
            b = self._outage(b)
            if b is None:
                continue
            if active and c.burst is not None and self._burst_lost(b.d_id):
                self.counters["burst_lost"] += 1
                continue
            if active and c.packet_loss and self.rng.uniform() < c.packet_loss:
                self.counters["lost"] += 1
                continue
            b = self.at_receiver(t, self._offset(b))
            if b is not None:
                out.append(b)
        return out

    def _outage(self, b):
        """``b`` under the GNSS-outage fault: itself, the held fix, or None (no fix)."""
        c = self.c
        if any(s.covers(b.t, b.d_id) for s in c.gnss_outages):
            last = self._last_fix.get(b.d_id)
            if c.gnss_outage_mode == "drop" or last is None:
                self.counters["gnss_dropped"] += 1
                return None
            self.counters["gnss_held"] += 1
            return self._held(last, b.t)
        self._last_fix[b.d_id] = b
        return b

    def _offset(self, b):
        off = self._offsets.get(b.d_id, self._offsets.get(None, 0.0))
        return dataclasses.replace(b, t=b.t + off) if off else b

    def sender_fix(self, b):
        """The sender-side faults on one fix ``b`` (record as in :meth:`beacons`) about to be
        sent: GNSS outage (None: no fix, so no beacon; or the held fix) and the sender's clock
        offset on its time stamp. Fixes of one sender must come in time order."""
        b = self._outage(b)
        return None if b is None else self._offset(b)

    def at_receiver(self, t: float, b):
        """A beacon ``b`` handed on at receiver time ``t`` [s]: a stamp up to
        ``future_tolerance`` ahead is clamped to ``t`` (``clamped``), one further ahead dropped
        (``future``, returns None)."""
        if b.t > t:
            if b.t > t + self.c.future_tolerance:
                self.counters["future"] += 1
                return None
            b = dataclasses.replace(b, t=t)
            self.counters["clamped"] += 1
        return b

    def link_lost(self, t: float, sender: str, receivers: np.ndarray) -> np.ndarray:
        """(k,) bool: which of the ``receivers`` (k,) non-negative integer ids lose the packet
        ``sender`` broadcast at ``t`` [s], drawn per link (module docstring): the link's
        Gilbert–Elliott chain (if ``burst``; counted ``burst_lost``), then i.i.d.
        ``packet_loss`` (``lost``). All False outside the ``active`` spans."""
        rx = np.asarray(receivers, np.intp)
        lost = np.zeros(rx.shape, bool)
        c = self.c
        if rx.size == 0 or not c.is_active(t):
            return lost
        ge = c.burst
        if ge is not None:
            state = self._links.get(sender)
            need = int(rx.max()) + 1
            if state is None or state.size < need:
                grown = np.full(max(need, 0 if state is None else state.size), -1, np.int8)
                if state is not None:
                    grown[:state.size] = state
                self._links[sender] = state = grown
            s = state[rx]
            new = s < 0
            if new.any():
                s[new] = self.rng.uniform(size=int(new.sum())) < ge.bad_share
            u = self.rng.uniform(size=(2, rx.size))
            bad = np.where(s == 1, u[0] >= ge.p_bad_to_good, u[0] < ge.p_good_to_bad)
            state[rx] = bad
            lost = u[1] < np.where(bad, ge.loss_bad, ge.loss_good)
            self.counters["burst_lost"] += int(lost.sum())
        if c.packet_loss:
            iid = (self.rng.uniform(size=rx.size) < c.packet_loss) & ~lost
            self.counters["lost"] += int(iid.sum())
            lost |= iid
        return lost

    def _held(self, last, t_b: float):
        tau = t_b - last.t
        pos, cov = last.position, last.position_cov
        if getattr(last, "velocity", None) is not None:
            pos = pos + tau * last.velocity
            cov = cov + tau**2 * last.velocity_cov
        cov = cov + (0.5 * self.c.hold_accel * tau**2) ** 2 * np.eye(3)
        return dataclasses.replace(last, t=t_b, position=pos, position_cov=cov)

    def vd(self, t: float, vd_pids: Sequence, truth: Sequence | None = None):
        """VD P-IDs (records with ``source``) left at time ``t`` [s]; with ``truth`` (one label
        per P-ID) returns ``(vd, truth)`` filtered alike."""
        c = self.c
        keep = []
        active = c.is_active(t)
        for i, p in enumerate(vd_pids):
            if any(s.covers(t, getattr(p, "source", None)) for s in c.sensor_dropouts):
                self.counters["sensor_dropped"] += 1
                continue
            if active and c.detector_miss and self.rng.uniform() < c.detector_miss:
                self.counters["missed"] += 1
                continue
            keep.append(i)
        vd = [vd_pids[i] for i in keep]
        if truth is None:
            return vd
        return vd, [truth[i] for i in keep]


def parse_span(text: str, option: str, target: str | None = None) -> Span:
    """``"START:END"`` [s] → :class:`Span` for ``target``; a :class:`ConfigError` naming
    ``option`` otherwise."""
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise ConfigError(f"{option} {text!r}: expected START:END in seconds") from None
    return Span(a, b, target)


def _targeted(text: str, option: str, fields: int, default_d_id: str | None = None,
              senders: Collection[str] | None = None) -> tuple[str | None, list[str]]:
    """``[D_ID:]F1:…:Fk`` → (D-ID, the k fields); no D-ID gives ``default_d_id``. With
    ``senders``, a D-ID that is not one of them raises (the stream has no such sender)."""
    parts = text.split(":")
    if len(parts) == fields + 1:
        who, rest = parts[0], parts[1:]
    elif len(parts) == fields:
        who, rest = default_d_id, parts
    else:
        raise ConfigError(f"{option} {text!r}: expected [D_ID:]{':'.join(['…'] * fields)}")
    if senders is not None and who not in senders:
        raise ConfigError(f"{option} {text!r}: {who!r} sends no beacons here (senders: "
                          f"{', '.join(sorted(senders))})")
    return who, rest


def _manoeuvre(text: str, senders: Collection[str] | None) -> Manoeuvre:
    """``D_ID:T:DVE,DVN,DVU[:DURATION]`` [s, m/s] → :class:`Manoeuvre`."""
    parts = text.split(":")
    try:
        if len(parts) not in (3, 4):
            raise ValueError
        dv = tuple(float(x) for x in parts[2].split(","))
        if len(dv) != 3:
            raise ValueError
        move = Manoeuvre(parts[0], float(parts[1]), dv,
                         float(parts[3]) if len(parts) == 4 else None)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"--manoeuvre {text!r}: expected D_ID:T:DVE,DVN,DVU[:DURATION]"
                          ) from None
    if senders is not None and move.d_id not in senders:
        raise ConfigError(f"--manoeuvre {text!r}: {move.d_id!r} is not a vehicle here "
                          f"(vehicles: {', '.join(sorted(senders))})")
    return move


def faults_from_options(packet_loss: float = 0.0, burst_length: float = 0.0,
                        detector_miss: float = 0.0, fault_span: str = "",
                        sensor_dropouts: Sequence[str] = (), gnss_outages: Sequence[str] = (),
                        gnss_outage_mode: str = "drop", clock_offsets: Sequence[str] = (),
                        manoeuvres: Sequence[str] = (), default_d_id: str | None = None,
                        senders: Collection[str] | None = None) -> FaultConfig | None:
    """The :class:`FaultConfig` of CLI options (None when every one is off).

    ``burst_length`` > 0: Gilbert–Elliott bursts of that mean length [packets] at the mean loss
    ``packet_loss`` (:meth:`GilbertElliott.from_loss`); ``fault_span`` ``START:END`` [s]: when
    loss and misses apply; ``sensor_dropouts`` ``SENSOR:START:END`` (camera|radar);
    ``gnss_outages`` ``[D_ID:]START:END``; ``clock_offsets`` ``[D_ID:]SECONDS``; ``manoeuvres``
    ``D_ID:T:DVE,DVN,DVU[:DURATION]`` [s, m/s]. No D-ID means ``default_d_id`` (None: every
    vehicle); with ``senders`` (the D-IDs whose beacons the stream carries) any other D-ID is
    refused. Bad text raises :class:`ConfigError` naming the option."""
    if not (packet_loss or burst_length or detector_miss or sensor_dropouts or gnss_outages
            or clock_offsets or manoeuvres):
        return None
    burst = None
    if burst_length:
        if not packet_loss:
            raise ConfigError("--burst-length needs --packet-loss (the mean loss of the bursts)")
        burst, packet_loss = GilbertElliott.from_loss(packet_loss, burst_length), 0.0
    drops = []
    for d in sensor_dropouts:
        sensor, _, rest = d.partition(":")
        if sensor not in ("camera", "radar"):
            raise ConfigError(f"--sensor-dropout {d!r}: sensor must be camera or radar")
        drops.append(parse_span(rest, "--sensor-dropout", sensor))
    outages = []
    for o in gnss_outages:
        who, span = _targeted(o, "--gnss-outage", 2, default_d_id, senders)
        outages.append(parse_span(":".join(span), "--gnss-outage", who))
    offsets = []
    for c in clock_offsets:
        who, (sec,) = _targeted(c, "--clock-offset", 1, default_d_id, senders)
        try:
            offsets.append((who, float(sec)))
        except ValueError:
            raise ConfigError(f"--clock-offset {c!r}: SECONDS must be a number") from None
    moves = [_manoeuvre(m, senders) for m in manoeuvres]
    return FaultConfig(
        packet_loss=packet_loss, burst=burst, detector_miss=detector_miss,
        active=(parse_span(fault_span, "--fault-span"),) if fault_span else (),
        sensor_dropouts=tuple(drops), gnss_outages=tuple(outages),
        gnss_outage_mode=gnss_outage_mode, clock_offsets=tuple(offsets),
        manoeuvres=tuple(moves))
