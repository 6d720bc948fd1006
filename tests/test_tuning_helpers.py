"""Shared helpers of the tuning tests (no tests of its own): job texts and test-only blackboxes,
importable by worker processes, which is why they live in a module of their own."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

SMC3_JOB = """
[plant]
preset = "qi2019"

[controller]
name = "smc3"

[[free]]
name = "omega"
low = 20.0
high = 300.0

[[free]]
name = "xi"
low = 0.3
high = 4.0

[[free]]
name = "epsilon"
low = 1e-4
high = 5e-3
log = true

[[scenario]]
name = "{scenario}"

[backend]
name = "{backend}"
seed = {seed}

[budget]
evaluations = {evaluations}
"""


def smc3_job(tmp_path: Path, *, scenario="step30", backend="nomad", seed=1, evaluations=12, name="job.toml",
             extra: str = "") -> Path:
    path = Path(tmp_path) / name
    path.write_text(SMC3_JOB.format(scenario=scenario, backend=backend, seed=seed, evaluations=evaluations) + extra)
    return path


BAD_JOB = """
[plant]
preset = "qi2019"

[controller]
name = "smc3"

[[free]]
name = "omega"
low = 0.01
high = 1.0
start = 0.7

[[free]]
name = "xi"
low = 0.0
high = 1.0
start = 0.2

[objective]
metric = "itae"

[[constraint]]
metric = "sps"
max = 15.0

[backend]
name = "{backend}"
seed = 3
block = 4

[budget]
evaluations = {evaluations}
timeout = 0.4
"""


def bad_blackbox(task):
    """A test-only objective on (omega, xi) in [0, 1]^2 with its minimum at (0.3, 0.3), feasible
    where sps = 40·xi <= 15 (xi <= 0.375).  It raises for omega > 0.8, returns NaN for
    0.6 < omega <= 0.8, hangs (far past the timeout) for xi > 0.85, and is undefined (NaN) where
    the simulation would "diverge" for omega < 0.05 — so each kind of failure covers part of the domain."""
    s = task["settings"]
    w, x = s["omega"], s["xi"]
    if w > 0.8:
        raise RuntimeError("simulated crash")
    if x > 0.85:
        time.sleep(60)
    if 0.6 < w <= 0.8 or w < 0.05:
        return {"itae": math.nan, "sps": 1.0}
    return {"itae": 1.0 + (w - 0.3) ** 2 + (x - 0.3) ** 2, "sps": 40.0 * x}


def journal_records(path: Path, drop=("wall_s", "worker")):
    recs = [json.loads(line) for line in Path(path).read_text().splitlines()]
    for r in recs:
        for k in drop:
            r.pop(k, None)
    return sorted(recs, key=lambda r: r["index"])


def bad_blackbox_np(task):
    """A test-only objective of DVMPC1's integer horizon: |n_p - 7| + 1, SPS 10 (feasible)."""
    n = task["settings"]["n_p"]
    if not isinstance(n, int):
        raise TypeError(f"n_p must reach the evaluator as an int, got {n!r}")
    return {"itae": abs(n - 7) + 1.0, "sps": 10.0}
