"""Make ``data/bench_export_twincat.csv``: a shipped log rewritten as a German-locale PLC export.

The export imitates what a TwinCAT-Scope-like logger writes on a German Windows machine: a preamble,
``;`` between fields, decimal commas, time in ms, position in mm, **gauge** pressures in bar,
digital-output columns ``DO_V1..DO_V4`` for the valves, an extra channel (a supply-line temperature)
and time stamps with clock jitter.  It is synthetic and says so in its preamble; it is made from
``data/bench_openloop.csv`` (itself synthetic, see ``identification/make_data.py``) by
:func:`twincat_text`, reproducibly (fixed seed)::

    python -m data.make_twincat_export            # rewrites data/bench_export_twincat.csv

How the values are made: the stamp of row k is ``t_k + e_k`` with ``e_k`` uniform in ±``jitter``
(default ±0.2 ms, 20 % of the 1 ms period); the measurements of row k are the source log's signals
interpolated linearly at that stamp (the sample was taken when the clock says), the valve outputs
of row k are the source row's commands.  Rounding: time 3 decimals of ms (1 µs), position 4 decimals
of mm (0.1 µm), pressure 5 decimals of bar (1 Pa), temperature 0.1 °C.  Gauge pressure is the
absolute pressure minus ``p_atm`` = 1e5 Pa (the qi2019 plant's atmosphere), so the import needs
``--p-atm 100000``.  The command that brings it back is in the README and ``data/schema_twincat.toml``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "bench_openloop.csv"
TARGET = HERE / "bench_export_twincat.csv"
HEADER = ("Zeit [ms]", "DO_V1", "DO_V2", "DO_V3", "DO_V4", "Position [mm]", "Druck A [bar]", "Druck B [bar]",
          "Temperatur Zuluft [°C]")


def _de(x: np.ndarray, decimals: int) -> list[str]:
    """Numbers with ``decimals`` decimals and a decimal comma (no thousands separators)."""
    return [f"{v:.{decimals}f}".replace(".", ",") for v in np.asarray(x, dtype=float).tolist()]


def twincat_text(log, *, jitter: float = 2e-4, seed: int = 7, p_atm: float = 1e5, source: str = "a log") -> str:
    """The export text of ``log`` (a :class:`pneumaopt.logs.Log` with y, pa, pb on a uniform grid).

    jitter : half-width of the uniform clock jitter of the time stamps [s] (0: none)
    seed   : seed of the jitter and of the temperature channel's noise
    p_atm  : atmosphere subtracted to make gauge pressures [Pa]
    """
    rng = np.random.default_rng(seed)
    t = np.asarray(log.t, dtype=float)
    n = t.size
    stamp = t + (rng.uniform(-jitter, jitter, n) if jitter > 0 else 0.0)
    stamp = np.clip(stamp, t[0], t[-1])  # the first and last stamps stay inside the source's span
    y = np.interp(stamp, t, log.y)
    pa = np.interp(stamp, t, log.pa)
    pb = np.interp(stamp, t, log.pb)
    temp = 21.4 + 0.3 * np.sin(2 * np.pi * stamp / 7.0) + rng.normal(0.0, 0.05, n)
    cols = [_de(stamp * 1e3, 3)] + [[str(int(v)) for v in log.valves[:, k]] for k in range(4)] + \
        [_de(y * 1e3, 4), _de((pa - p_atm) / 1e5, 5), _de((pb - p_atm) / 1e5, 5), _de(temp, 1)]
    pre = [
        "TwinCAT Scope Export;Version 3.1.4024",
        f"SYNTHETISCH / SYNTHETIC: made by data/make_twincat_export.py from {source} (pneumaopt), seed {seed}, "
        f"jitter +-{jitter * 1e3:g} ms, gauge pressures against {p_atm:g} Pa;",
        "Projekt;Pneumatik-Prüfstand Zylinder DGPL-25-600",
        "Datum;16.12.2026;Uhrzeit;14:03:12",
        "Abtastzeit [ms];1",
        "Kanäle;9",
        "",
    ]
    body = [";".join(HEADER)] + [";".join(row) for row in zip(*cols)]
    return "\r\n".join(pre + body) + "\r\n"


def main(argv=None) -> int:
    from pneumaopt import atomic
    from pneumaopt.logs import read_log

    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else TARGET
    log = read_log(SOURCE)
    atomic.write_text(out, twincat_text(log, source="data/bench_openloop.csv"))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
