"""The bundle on small targets: cross-compilation for a Cortex-M4F, code and data size, worst-case stack.

:func:`target_report` compiles the unit with ``arm-none-eabi-gcc`` for a Cortex-M4F
(``-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16``, warnings are errors) and with the
host compiler, each with ``-fstack-usage -fcallgraph-info=su``, and reports per target:

* ``text``, ``data``, ``bss`` [bytes] of the object (``size``; ``text`` includes the constants and
  the selftest vectors, ``data`` and ``bss`` are 0: the unit has no mutable globals);
* ``stack`` [bytes]: the worst case over the call graph below each API function — the sum of the
  frames along the deepest chain, a recursive function counted ``depth`` times (DVMPC's
  depth-first search recurses once per move plus the leaf: ``n_moves + 1``), every call into the
  runtime (libm, the soft-float helpers of ``libgcc``) allowed :data:`EXTERNAL_FRAME` bytes.  A
  frame GCC reports as ``dynamic`` (not bounded) makes the bound unknown (``None``).
"""
from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..errors import SolverError

ARM_CC = "arm-none-eabi-gcc"
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
#: stack allowed to each call into the runtime (newlib's libm, libgcc's soft-float) [bytes]
EXTERNAL_FRAME = 256
API = ("init", "step", "selftest", "info")


def parse_callgraph(ci_text: str):
    """(frames {function: (bytes, qualifier) | None}, edges {function: set(callees)}) from a
    ``-fcallgraph-info=su`` file; functions are named without the file prefix."""
    frames, edges = {}, {}
    for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', ci_text):
        name = m.group(1).split(":")[-1]
        su = re.search(r"(\d+) bytes \(([^)]+)\)", m.group(2))
        frames[name] = (int(su.group(1)), su.group(2)) if su else None
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci_text):
        edges.setdefault(m.group(1).split(":")[-1], set()).add(m.group(2).split(":")[-1])
    return frames, edges


def worst_stack(frames, edges, root: str, recursion: dict[str, int]) -> tuple[int | None, list[str]]:
    """Worst-case stack [bytes] below ``root`` and the chain that attains it."""
    def base(f):
        return re.sub(r"(\.(constprop|isra|part|cold)\.\d+)+$", "", f)

    def walk(f, path):
        info = frames.get(f)
        if info is None:  # runtime function (no frame information): a fixed allowance
            return EXTERNAL_FRAME, [f]
        size, qual = info
        if "dynamic" in qual and "bounded" not in qual:
            return None, [f]
        mult = 1
        best, chain = 0, []
        for g in sorted(edges.get(f, ())):
            if g == f:
                mult = recursion.get(base(f))
                if mult is None:
                    raise SolverError(f"function {f} recurses without a known depth bound: no worst-case stack")
                continue
            if g in path:
                raise SolverError(f"call cycle {' -> '.join(path + [g])}: no stack bound")
            s, c = walk(g, path + [g])
            if s is None:
                return None, [f] + c
            if s > best:
                best, chain = s, c
        return size * mult + best, [f] + chain
    return walk(root, [root])


def _compile(cc: str, flags, folder: Path, name: str, tmp: Path) -> dict:
    src = folder / f"pn_{name}.c"
    obj = tmp / f"pn_{name}.o"
    from .bundle import SIZE_CFLAGS
    proc = subprocess.run([cc, *SIZE_CFLAGS, "-Werror", *flags, "-fstack-usage", "-fcallgraph-info=su", "-I", str(folder), "-c", str(src),
                           "-o", str(obj)], capture_output=True, text=True, cwd=tmp)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip()[:600]}
    size_tool = shutil.which(cc.replace("gcc", "size")) if "none-eabi" in cc else shutil.which("size")
    out = {"compiler": subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0],
           "flags": " ".join(flags)}
    if size_tool:
        line = subprocess.run([size_tool, str(obj)], capture_output=True, text=True).stdout.splitlines()[1].split()
        out.update(text=int(line[0]), data=int(line[1]), bss=int(line[2]))
    ci = obj.with_suffix(".ci")
    frames, edges = parse_callgraph(ci.read_text())
    return out | {"_graph": (frames, edges)}


def target_report(folder, name: str, recursion: dict[str, int] | None = None) -> dict:
    """Size and worst-case stack of the unit for the Cortex-M4F (when ``arm-none-eabi-gcc`` is
    installed) and for the host compiler (see the module doc)."""
    from ..native import compiler
    folder = Path(folder)
    targets = {}
    if shutil.which(ARM_CC):
        targets["cortex-m4f"] = (shutil.which(ARM_CC), ARM_FLAGS)
    else:
        targets["cortex-m4f"] = None
    host = compiler()
    if host:
        targets["host"] = (host, ())
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key, spec in targets.items():
            if spec is None:
                report[key] = {"skipped": f"{ARM_CC} is not installed (apt-get install gcc-arm-none-eabi)"}
                continue
            r = _compile(spec[0], spec[1], folder, name, Path(tmp))
            if "error" in r:
                report[key] = r
                continue
            frames, edges = r.pop("_graph")
            stacks = {}
            for f in API:
                fn = f"pn_{name}_{f}"
                if fn in frames:
                    s, chain = worst_stack(frames, edges, fn, recursion or {})
                    stacks[f] = {"bytes": s, "chain": chain}
            r["stack"] = stacks
            r["stack_step_bytes"] = stacks.get("step", {}).get("bytes")
            report[key] = r
    report["external_frame_allowance"] = EXTERNAL_FRAME
    return report
