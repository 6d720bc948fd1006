"""The shipped synthetic bench logs: made with the exact simulator from a documented truth.

``python -m identification.make_data [DIR]`` (default ``data/``) writes, deterministically:

* ``truth_bench.toml`` — the truth: the qi2019 plant with its valve and friction values moved
  10–30 % away from Qi, Bone & Zhang 2019, Table 1 (:data:`TRUTH_CHANGES`);
* ``bench_valve_locked.csv`` — a locked-piston valve test at mid-stroke (10 s: modes 1, 2, 3 held
  for 5–300 ms), pressures only;
* ``bench_openloop.csv`` — open-loop mode pulses with the piston free (10 s);
* ``bench_closedloop.csv`` — SMC3 (default settings) tracking steps between 0.15 and 0.45 m (10 s).

Every log is sampled at 1 kHz through the Qi, Bone & Zhang 2019 bench sensors (``SensorModel.bench(seed)``:
0.01 mm encoder, 1 kPa noise, 95 Hz low-pass) and says so in its header comments, with
``# synthetic: yes`` and the truth's values.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from pneumaopt import atomic
from pneumaopt.logs import write_log
from pneumaopt.params import load_plant
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator

#: the truth: changes to the qi2019 preset (each 10–30 % away from Table 1)
TRUTH_CHANGES = {
    "c_fill": 2.0e-6,      # +18 %
    "c_dis": 5.2e-9,       # -15 %
    "c_choked": 2.2e-8,    # -17 %
    "tau_open": 4.6e-3,    # +15 %
    "tau_close": 1.3e-3,   # +30 %
    "fs_pos": 63.0,        # +17 %
    "fs_neg": 41.0,        # -15 %
    "fc_pos": 70.0,        # -14 %
    "fc_neg": 90.0,        # +15 %
    "cv_pos": 10.0,        # +27 %
    "cv_neg": 18.0,        # -22 %
    "vs_pos": 0.30,        # -19 %
    "vs_neg": 0.44,        # +22 %
}
TS = 1e-3


def truth():
    """The truth parameter set (qi2019 with :data:`TRUTH_CHANGES`)."""
    return load_plant("qi2019").replace(**TRUTH_CHANGES)


def valve_test_modes(duration: float, seed: int, Ts: float = TS) -> np.ndarray:
    """Modes for a locked-piston valve test: 1, 3, 2, 3, ... each held 5–300 ms (random, seeded)."""
    rng = np.random.Generator(np.random.PCG64(seed))
    n = int(round(duration / Ts))
    out, cycle, i = [], (1, 3, 2, 3), 0
    while len(out) < n:
        mode = cycle[i % 4]
        hold = int(rng.integers(5, 301)) if mode != 3 else int(rng.integers(20, 201))
        out += [mode] * hold
        i += 1
    return np.array(out[:n], dtype=np.int64)


def openloop_modes(params, duration: float, seed: int, Ts: float = TS, y0: float = 0.3) -> np.ndarray:
    """Open-loop mode pulses that keep a free piston mid-stroke: pulses of 1 or 2 lasting 10–60 ms
    followed by 150–400 ms of mode 3; the direction of each pulse is chosen (while generating, from
    the simulated position) to head back towards mid-stroke when the piston is far from it."""
    rng = np.random.Generator(np.random.PCG64(seed))
    sim = Simulator(params)
    n = int(round(duration / Ts))
    modes: list[int] = []
    L = params.stroke
    while len(modes) < n:
        y = y0 if not modes else sim.run(np.array(modes), y0=y0).x_end[0]
        if y < 0.35 * L:
            m = 1
        elif y > 0.65 * L:
            m = 2
        else:
            m = int(rng.choice([1, 2]))
        modes += [m] * int(rng.integers(10, 61)) + [3] * int(rng.integers(150, 401))
    return np.array(modes[:n], dtype=np.int64)


def step_reference(duration: float, seed: int, low: float = 0.15, high: float = 0.45, hold: float = 1.0):
    """Steps between ``low`` and ``high`` [m], a new one every ``hold`` s (seeded)."""
    rng = np.random.Generator(np.random.PCG64(seed))
    values = rng.uniform(low, high, int(np.ceil(duration / hold)) + 1)

    def ref(t):
        return values[np.minimum((np.asarray(t) / hold).astype(int), values.size - 1)]
    return ref


def _truth_keys(params) -> list[str]:
    """The keys a log's header reports: the changed ones of :data:`TRUTH_CHANGES` for qi2019, those
    that differ from the preset for another model."""
    if params.MODEL == "qi2019":
        return list(TRUTH_CHANGES)
    preset = load_plant(params.MODEL)
    return [k for k in params.keys() if getattr(params, k) != getattr(preset, k)]


def _meta(kind: str, params, seed: int, extra: dict | None = None) -> dict:
    meta = {"synthetic": "yes — made by identification/make_data.py with pneumaopt.simulation.Simulator",
            "experiment": kind, "model": params.MODEL,
            "truth": " ".join(f"{k}={getattr(params, k)!r}" for k in _truth_keys(params)),
            "sensors": "bench", "sensor_seed": str(seed), "pressure_cutoff_hz": "95.0",
            "encoder_resolution_m": "1e-05", "pressure_noise_pa": "1000.0", "sampling_period_s": repr(TS)}
    meta.update(extra or {})
    return meta


def make_valve_log(params, duration: float, seed: int, y0: float = 0.3, sensors: SensorModel | None = None):
    res = Simulator(params, sensors=sensors or SensorModel.bench(seed)).run(valve_test_modes(duration, seed),
                                                                           y0=y0, locked=True)
    cols = res.log_columns(include_true_velocity=False)
    cols["mode"] = np.asarray(valve_test_modes(duration, seed))
    return cols, _meta("locked-piston valve test", params, seed, {"locked": "true", "y0_m": repr(y0)})


def make_openloop_log(params, duration: float, seed: int, y0: float = 0.3, sensors: SensorModel | None = None):
    modes = openloop_modes(params, duration, seed, y0=y0)
    res = Simulator(params, sensors=sensors or SensorModel.bench(seed)).run(modes, y0=y0)
    cols = res.log_columns(include_true_velocity=False)
    cols["mode"] = modes
    return cols, _meta("open-loop mode pulses, piston free", params, seed, {"y0_m": repr(y0)})


def make_closedloop_log(params, duration: float, seed: int, y0: float = 0.3, sensors: SensorModel | None = None):
    from pneumaopt.controllers.base import controller_class
    ctrl = controller_class("smc3")(params)
    res = Simulator(params, sensors=sensors or SensorModel.bench(seed)).run_closed_loop(
        ctrl, step_reference(duration, seed), duration, y0=y0)
    cols = res.log_columns(include_true_velocity=False)
    return cols, _meta("closed loop, SMC3 default settings, steps 0.15-0.45 m every 1 s", params, seed,
                       {"y0_m": repr(y0), "controller": "smc3"})


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m identification.make_data",
                                 description="Write the shipped synthetic truth and bench logs (deterministic).")
    ap.add_argument("dir", nargs="?", default=str(Path(__file__).resolve().parent.parent / "data"),
                    help="folder to write into (default: the repository's data/)")

    def error(message):  # one line, exit 2 (an option such as --help was once taken for a folder name)
        print(f"{ap.prog}: error: {message} (see '{ap.prog} --help')", file=sys.stderr)
        raise SystemExit(2)

    ap.error = error
    out = Path(ap.parse_args(sys.argv[1:] if argv is None else argv).dir)
    out.mkdir(parents=True, exist_ok=True)
    p = truth()
    atomic.write_text(out / "truth_bench.toml",
        "# synthetic truth of data/bench_*.csv (identification/make_data.py): qi2019 with the valve and\n"
        "# friction values moved 10-30 % from Qi, Bone & Zhang 2019, Table 1\n"
        + p.to_toml(provenance={"synthetic": "yes", "base": "qi2019 preset", "changed": sorted(TRUTH_CHANGES)}))
    for name, maker, seed in (("bench_valve_locked.csv", make_valve_log, 11),
                              ("bench_openloop.csv", make_openloop_log, 12),
                              ("bench_closedloop.csv", make_closedloop_log, 13)):
        cols, meta = maker(p, 10.0, seed)
        write_log(out / name, cols, meta=meta)
        print(f"wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
