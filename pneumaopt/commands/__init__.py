"""The core package's commands, one module each (``replay``, ``plot``, ``simulate``, ``compare``,
``gap``): each defines ``add_arguments(parser)`` and ``run(args) -> int``, and
:data:`pneumaopt.cli.COMMANDS` names it.  Helpers the commands share live here.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import DataError


def noise_seed(args, command: str) -> int:
    """The sensor-noise seed of ``--seed``: only the bench sensors have noise, so ``--seed`` without
    ``--sensors bench`` is bad input (it would be silently ignored); default 0."""
    seed = getattr(args, "seed", None)
    if seed is None:
        return 0
    if getattr(args, "sensors", "ideal") != "bench":
        raise DataError(f"pneumaopt {command}: --seed {seed} has no effect with --sensors {args.sensors} (the ideal "
                        f"sensors add no noise). Add --sensors bench, or drop --seed.")
    return int(seed)


def out_path(out, *, suffix: "str | None" = None, what: str = "the output") -> Path:
    """The output path, its folder created if needed (a folder that cannot be made is bad input).

    suffix : the file ending required (e.g. ``".toml"``), checked case-insensitively; ``what`` names
             the file in that error ("the fitted plant is a TOML file")
    """
    path = Path(out)
    if suffix is not None and path.suffix.lower() != suffix:
        raise DataError(f"--out {str(out)!r}: {what}; give a path ending in {suffix}.")
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"cannot create the output folder '{path.parent}': {exc.strerror or exc}. "
                            f"Choose an --out path in a folder you can write to.") from None
    return path


class Progress:
    """``progress(t, duration)`` for slow closed-loop runs (the MI-MPC reference takes minutes):
    silent for the first ``after_s`` seconds of wall time, then one line on stderr each time another
    tenth of the run is done ("simulate: 0.4 of 1 s simulated, 12 s wall")."""

    def __init__(self, command: str, after_s: float = 2.0):
        import time
        self.command, self.after_s, self.t0, self.shown = command, after_s, time.monotonic(), -1

    def __call__(self, t: float, duration: float) -> None:
        import sys
        import time
        wall = time.monotonic() - self.t0
        tenth = int(10 * t / duration) if duration > 0 else 10
        if wall >= self.after_s and tenth > self.shown:
            self.shown = tenth
            print(f"{self.command}: {t:.3g} of {duration:g} s simulated, {wall:.0f} s wall", file=sys.stderr,
                  flush=True)
