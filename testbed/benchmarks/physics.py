"""Physics-only flight speed: world steps per second and real-time factor with 1 and 2 vehicles.

Each vehicle runs the full stack every 240 Hz step: controller cascade, mixer, motor lag, one
``applyExternalForce`` per rotor, drag and yaw torque. No camera or sensors. The real-time factor
is simulated seconds per wall second (steps/s ÷ physics rate). The flight is the paper formation
at hover (M300 at 15 m, ZF-F1200 8 m behind at 10 m): the cost per step does not depend on the
manoeuvre while no rotor saturates.
"""

from __future__ import annotations

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register

_CHUNK_S = 2.0  # simulated seconds per timed call


def _rows(n_vehicles: int, ctx: BenchContext) -> list[BenchRow]:
    from testbed.sim.vehicle import Vehicle
    from testbed.sim.world import World

    with World(seed=ctx.seed) as w:
        Vehicle(w, "m300", "m300", (0.0, 0.0, 15.0))
        if n_vehicles == 2:
            Vehicle(w, "zf_f1200", "zf_f1200", (-8.0, 0.0, 10.0))
        steps = round(_CHUNK_S * w.config.physics_hz)
        t = median_time(lambda: w.step(steps), repeats=ctx.repeats(15))
        hz = w.config.physics_hz
    rate = steps / t
    label = f"{n_vehicles}_vehicle{'s' if n_vehicles > 1 else ''}"
    extra = {"vehicles": n_vehicles, "physics_hz": hz, "steps_per_call": steps}
    return [
        BenchRow("physics", f"flight_steps_per_s_{label}", rate, "steps/s",
                 note="world steps (all vehicles) per wall second", extra=extra),
        BenchRow("physics", f"flight_realtime_factor_{label}", rate / hz, "x",
                 note=f"simulated s per wall s at {hz:g} Hz", extra=extra),
    ]


@register("physics")
def flight_one_vehicle(ctx: BenchContext) -> list[BenchRow]:
    """One M300 hovering: steps/s and real-time factor."""
    return _rows(1, ctx)


@register("physics")
def flight_two_vehicles(ctx: BenchContext) -> list[BenchRow]:
    """M300 + ZF-F1200 in one world: steps/s and real-time factor (the paper scenario's load)."""
    return _rows(2, ctx)
