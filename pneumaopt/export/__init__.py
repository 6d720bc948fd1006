"""Export of a controller as a dependency-free C99 bundle for the real bench (docs: the README's
"Controller export" section).

* :mod:`.bundle` — the export: golden run, the bundle's files, build and check;
* one emitter module per controller (:mod:`.smc3`, :mod:`.smc7`, :mod:`.mbc7`, :mod:`.mode_mpc` for DVMPC1/DVMPC2,
  :mod:`.relay`, :mod:`.smc_ds`, :mod:`.pid_ds` for PID-DS and PID-PWM; :mod:`.ds` the shared DS
  modulator), on :mod:`.emitter` and :mod:`.cgen`;
* :mod:`.loop` — a compiled bundle in the closed loop (``pneumaopt simulate --controller DIR``);
* :mod:`.fmu` — the FMI 2.0 co-simulation FMU around the same C;
* :mod:`.cli` — ``pneumaopt export``.
"""
from .bundle import ExportResult, export_bundle, exportable

__all__ = ["ExportResult", "export_bundle", "exportable"]
