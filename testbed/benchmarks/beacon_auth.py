"""Beacon authentication cost: sign and verify per beacon under each scheme, against the plain
version-1 decode timed in the same process (ratio = auth time / plain decode time).

``verify`` is the whole receiver path of :class:`testbed.trust.auth.BeaconVerifier` for an
honest beacon (parse, key lookup, freshness and replay checks, signature check, state update);
the row's ``extra`` gives the share of one core a receiver needs that hears every beacon of the
paper's largest swarm (140 UAVs at the 10 Hz maximum beacon rate = 1 400 beacons/s).
``verify_sim_shared`` is the per-reception cost in a simulation where the receivers of a
broadcast share a :class:`~testbed.trust.auth.TagCache` (ratio against ``verify``).
"""

from __future__ import annotations

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register

SWARM_BEACONS_PER_S = 140 * 10  # paper's largest simulation × ETSI CAM maximum rate
RECEIVERS = 10  # receivers of each broadcast in the shared-cache row


@register("trust")
def beacon_sign_verify(ctx: BenchContext) -> list[BenchRow]:
    """µs per beacon: plain decode (baseline), sign and verify for Ed25519 and HMAC-SHA256-128."""
    from testbed.trust.auth import (
        SCHEMES,
        BeaconSigner,
        BeaconVerifier,
        TagCache,
        generate_keyring,
    )
    from testbed.trust.wire import Beacon, decode, encode

    n = 500
    t = 100.0
    beacons = [Beacon("10.0.0.7", k, t, 40.0001234, 116.3509876, 65.432, 3.21, 4.7, -1.25,
                      "hexacopter", (20, 20, 20)) for k in range(n)]
    plain = [encode(b) for b in beacons]
    reps = ctx.repeats(20)
    t_decode = median_time(lambda: [decode(p) for p in plain], reps) / n
    rows = [BenchRow("trust", "plain_decode", t_decode * 1e6, "µs/beacon",
                     note="version-1 decode (baseline)", extra={"beacons_per_call": n})]
    for scheme in SCHEMES:
        ring = generate_keyring(["10.0.0.7", "10.0.0.8"], scheme, seed=ctx.seed)
        signer = BeaconSigner(ring, "10.0.0.7")
        packets = [signer.sign(b) for b in beacons]
        t_sign = median_time(lambda s=signer: [s.sign(b) for b in beacons], reps) / n
        public = ring.public()

        def verify_all(ring=public, packets=packets) -> None:
            v = BeaconVerifier(ring)
            for p in packets:
                if not v.verify(p, t).accepted:
                    raise RuntimeError("benchmark beacon rejected")

        t_verify = median_time(verify_all, reps) / n

        def verify_shared(ring=public, packets=packets, m=RECEIVERS) -> None:
            cache = TagCache()
            vs = [BeaconVerifier(ring, tag_cache=cache) for _ in range(m)]
            for p in packets:
                for v in vs:
                    v.verify(p, t)

        t_shared = median_time(verify_shared, reps) / (n * RECEIVERS)
        size = len(packets[0])
        rows += [
            BenchRow("trust", f"{scheme}_sign", t_sign * 1e6, "µs/beacon",
                     baseline=t_decode * 1e6, ratio=t_sign / t_decode,
                     note=f"encode + tag, {size}-byte packet", extra={"packet_bytes": size}),
            BenchRow("trust", f"{scheme}_verify", t_verify * 1e6, "µs/beacon",
                     baseline=t_decode * 1e6, ratio=t_verify / t_decode,
                     note="full receiver check of an honest beacon",
                     extra={"packet_bytes": size,
                            "core_share_140uav_10hz": t_verify * SWARM_BEACONS_PER_S}),
            BenchRow("trust", f"{scheme}_verify_sim_shared", t_shared * 1e6, "µs/reception",
                     baseline=t_verify * 1e6, ratio=t_shared / t_verify,
                     note=f"simulation: {RECEIVERS} receivers share one TagCache",
                     extra={"receivers": RECEIVERS}),
        ]
    return rows
