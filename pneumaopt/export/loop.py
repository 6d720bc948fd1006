"""A compiled bundle in the closed loop (ctypes), in place of the Python controller.

:class:`BundleController` loads an export folder (its ``bundle.json`` and the unit compiled as a
shared library), gives ``step`` the same measurement and the same reference preview the Python
controller would use, and returns the C unit's commands.  With a double bundle the valve commands
are identical at every step; with a float bundle it also runs the double Python controller as a
shadow on the same measurements and reports how many decisions differ, and why.
"""
from __future__ import annotations

import ctypes
import json
import math
from pathlib import Path

import numpy as np

from ..controllers.base import ControllerConfig, Measurement, controller_class
from ..errors import ConfigError, DataError
from .cgen import STATUS_NAMES

MAX_SUB = 200
_MODES = {(1, 0, 0, 1): 1, (0, 1, 1, 0): 2, (0, 0, 0, 0): 3}


class PNMeasurement(ctypes.Structure):
    _fields_ = [("t", ctypes.c_double), ("y", ctypes.c_double), ("pa", ctypes.c_double), ("pb", ctypes.c_double),
                ("ps", ctypes.c_double), ("y_ref", ctypes.c_double)]


class PNCommand(ctypes.Structure):
    _fields_ = [("n_sub", ctypes.c_int32), ("valve", (ctypes.c_uint8 * 4) * MAX_SUB), ("status", ctypes.c_int32)]


class Unit:
    """The C functions of one compiled bundle and one instance's state buffer."""

    def __init__(self, lib_path, c_name: str):
        self.lib = ctypes.CDLL(str(lib_path))
        p = f"pn_{c_name}_"
        size = getattr(self.lib, p + "state_size")
        size.restype = ctypes.c_size_t
        self.state_bytes = int(size())
        self._init = getattr(self.lib, p + "init")
        self._init.argtypes = [ctypes.c_void_p, ctypes.POINTER(PNMeasurement)]
        self._step = getattr(self.lib, p + "step")
        self._step.argtypes = [ctypes.c_void_p, ctypes.POINTER(PNMeasurement), ctypes.c_void_p, ctypes.POINTER(PNCommand)]
        self.selftest = getattr(self.lib, p + "selftest")
        info = getattr(self.lib, p + "info")
        info.restype = ctypes.c_char_p
        self.info = info().decode()
        self.new_state()
        self.m = PNMeasurement()
        self.out = PNCommand()
        self._valves = np.frombuffer(self.out.valve, dtype=np.uint8).reshape(MAX_SUB, 4)

    def new_state(self):
        self.state = np.zeros(-(-self.state_bytes // 8) + 1)  # 8-byte aligned
        self.ptr = self.state.ctypes.data
        return self.state

    def set(self, t, y, pa, pb, ps, y_ref):
        m = self.m
        m.t, m.y, m.pa, m.pb, m.ps, m.y_ref = t, y, pa, pb, ps, y_ref

    def init(self, state_ptr=None):
        return self._init(state_ptr or self.ptr, ctypes.byref(self.m))

    def step(self, preview, state_ptr=None):
        pv = None if preview is None else np.ascontiguousarray(preview, dtype=float)
        st = self._step(state_ptr or self.ptr, ctypes.byref(self.m), None if pv is None else pv.ctypes.data,
                        ctypes.byref(self.out))
        return st, self._valves[: self.out.n_sub].copy()

    def diag(self, state=None):
        return (self.state if state is None else state)[:4].copy()


def replay(lib_path, c_name: str, golden, n_sub: int):
    """The unit's commands (nibble codes), statuses and diag on the golden run's measurements."""
    from .bundle import codes
    u = Unit(lib_path, c_name)
    cmd, status, diag = [], [], []
    for i in range(golden.n):
        u.set(*golden.meas[i])
        if i == 0:
            u.init()
        st, rows = u.step(golden.previews[i])
        cmd.append(codes(rows) if rows.shape[0] == n_sub else np.full(n_sub, -1))
        status.append(st)
        diag.append(u.diag())
    return np.array(cmd, dtype=np.int64), np.array(status, dtype=np.int64), diag


def is_bundle(spec) -> bool:
    try:
        p = Path(str(spec))
        return p.is_dir() and (p / "bundle.json").is_file()
    except (OSError, ValueError):
        return False


def read_manifest(folder) -> dict:
    path = Path(folder) / "bundle.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a readable bundle manifest ({exc}). Export the folder again with "
                        f"'pneumaopt export'.") from None
    if doc.get("format") != "pneumaopt-c-bundle":
        raise DataError(f"{path}: 'format' is {doc.get('format')!r}, expected 'pneumaopt-c-bundle'. Export the "
                        f"folder again with 'pneumaopt export'.")
    return doc


class BundleController:
    """An export folder as a controller of the simulator (see the module doc)."""

    def __init__(self, folder, params=None):
        from .bundle import emitter_class, shared_library
        from ..params import MODELS
        self.folder = Path(folder)
        self.manifest = man = read_manifest(self.folder)
        self.name = man["controller"]["name"]
        self.c_name = man["name"]
        cls = controller_class(self.name)
        self.settings = cls.settings_cls.from_dict(man["controller"]["settings"])
        model = man["plant"]["model"]
        if params is not None and params.MODEL != model:
            raise ConfigError(f"bundle {self.folder} was exported for a '{model}' plant; it cannot run on a "
                              f"'{params.MODEL}' plant. Simulate it with --plant {man['plant']['spec']}, or export "
                              f"again for this plant.")
        self.params = MODELS[model].from_dict(man["plant"]["parameters"])
        self.emitter = emitter_class(self.name)(self.params, self.settings, man["precision"])
        self.unit = Unit(shared_library(self.folder, self.c_name), self.c_name)
        self.period = float(man["period"])
        self.precision = man["precision"]
        self.status = "ok"
        self.config = ControllerConfig(self.name, self.settings, dict(man["controller"].get("provenance") or {}),
                                       str(self.folder))
        self.steps = 0
        self._log = None
        self._float_report = None

    def reset(self, m: Measurement, reference=None):
        self._preview = self.emitter.preview_source(reference, m.t)
        self._reference = reference
        self.unit.new_state()
        self.unit.set(m.t, m.y, m.pa, m.pb, m.ps, m.y_ref)
        self.unit.init()
        self.steps = 0
        self._float_report = None
        self._log = [] if self.precision == "float" else None

    def step(self, m: Measurement):
        self.unit.set(m.t, m.y, m.pa, m.pb, m.ps, m.y_ref)
        st, rows = self.unit.step(self._preview(m.t, m.y_ref))
        if st < 0:
            raise DataError(f"bundle {self.folder}: step at t = {m.t:g} s returned error {st}")
        self.status = STATUS_NAMES.get(st, str(st))
        if self._log is not None:  # compared with the double controller after the run (timing stays the C's)
            self._log.append((m, rows, self.status, self.unit.diag()))
        self.steps += 1
        if self.manifest.get("mode_output") and rows.shape[0] == 1:
            return _MODES.get(tuple(int(v) for v in rows[0]), rows.astype(np.int8))
        return rows.astype(np.int8)

    def float_vs_double(self) -> dict:
        """The double Python controller fed the measurements the float bundle saw: how many
        decisions differ, the first few with their decision variables, and why."""
        if self._float_report is not None or not self._log:
            return self._float_report or {}
        from ..valves import command_rows
        shadow = self.config.build(self.params)
        differ = []
        for i, (m, rows, status, diag) in enumerate(self._log):
            if i == 0:
                shadow.reset(m, self._reference)
            ref = command_rows(shadow.step(m), rows.shape[0])
            if shadow.status != status or not np.array_equal(ref, rows):
                differ.append({"t": m.t, "double_status": shadow.status, "float_status": status,
                               "double_diag": list(self.emitter.python_diag(shadow)), "float_diag": diag[:3].tolist()})
        from .bundle import classify_difference
        for d in differ[:5]:
            d["why"] = classify_difference(d["double_diag"], d["float_diag"])
        why = ("none differs" if not differ else
               f"first at t = {differ[0]['t']:.4f} s, double '{differ[0]['double_status']}', float "
               f"'{differ[0]['float_status']}' ({self.emitter.diag_doc()}): {differ[0]['why']}")
        self._float_report = {"steps": len(self._log), "differ": len(differ), "first": differ[:5], "why": why}
        return self._float_report

    # ---- reports --------------------------------------------------------------------------------
    def bundle_report(self, run) -> dict:
        """What ``simulate`` reports about the bundle: precision, float differences, provenance check."""
        out = {"folder": str(self.folder), "precision": self.precision, "info": self.unit.info}
        if self.precision == "float":
            out["float_vs_double"] = self.float_vs_double()
        out["provenance_metrics"] = provenance_check(self.config.provenance, run)
        return out

    def format_report(self, run) -> list[str]:
        rep = self.bundle_report(run)
        lines = [f"  {'C bundle':<22} {self.folder} ({self.precision}), compiled unit in the loop"]
        pm = rep["provenance_metrics"]
        if pm is not None:
            text = "reproduced exactly" if pm["reproduced"] else f"DIFFER: {pm['differences']}"
            lines.append(f"  {'tuned metrics':<22} {text} (scenario {pm['scenario']})")
        fl = rep.get("float_vs_double")
        if fl:
            lines.append(f"  {'float vs double':<22} {fl['differ']} of {fl['steps']} decisions differ; {fl['why']}")
        return lines


def provenance_check(prov: dict, run) -> dict | None:
    """Compare the metrics a tuned config recorded for this scenario (and mass) with the run's."""
    scen = (prov or {}).get("scenarios") or {}
    label = run.scenario.label
    rec = scen.get(label)
    if rec is None:
        for v in scen.values():
            if v.get("name") == run.scenario.name and (v.get("mass") is None) == (run.scenario.mass is None):
                rec = v
                break
    if not rec or "metrics" not in rec:
        return None
    got = run.metrics()
    diff = {}
    for k, v in rec["metrics"].items():
        g = got.get(k)
        nan_v = v is None or (isinstance(v, float) and math.isnan(v))
        nan_g = g is None or (isinstance(g, float) and math.isnan(g))
        same = (nan_v and nan_g) or (not nan_v and not nan_g and float(v) == float(g))
        if not same:
            diff[k] = {"recorded": v, "run": g}
    return {"scenario": label, "reproduced": not diff, "differences": diff}
