"""Compiled CasADi functions: content-keyed cache, fallback without a compiler or on failure."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pneumaopt import native


def _fun(scale=2.0, name="f"):
    x = ca.SX.sym("x", 3)
    M = ca.SX.sym("M", 2, 3)
    return ca.Function(name, [x, M], [scale * ca.sin(x), ca.mtimes(M, x)], ["x", "M"], ["y", "z"])


def test_compiled_call_matches_casadi_and_is_cached_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    if native.compiler() is None:
        pytest.skip("no C compiler on this machine")
    (call,) = native.compile_functions([_fun()], "t1")
    assert call.compiled
    x, M = np.array([0.1, -0.2, 0.3]), np.arange(6.0).reshape(2, 3)
    y, z = call(x, M)
    ref = _fun()(x, M)
    assert np.allclose(y, np.array(ref[0]).ravel(), rtol=1e-15, atol=0)  # same algebra, no fast-math
    assert np.allclose(z, np.array(ref[1]).ravel(), rtol=1e-15, atol=0)
    libs = sorted(tmp_path.glob("t1_*.so"))
    assert len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    native.compile_functions([_fun()], "t1")           # same content: reused, not rebuilt
    assert libs[0].stat().st_mtime_ns == stamp and len(list(tmp_path.glob("t1_*.so"))) == 1
    native.compile_functions([_fun(3.0)], "t1")        # other content: another library
    assert len(list(tmp_path.glob("t1_*.so"))) == 2


def test_allocation_free_run_uses_the_input_buffers(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    for call in (native.compile_functions([_fun()], "t2")[0], native.compile_functions([_fun()], "t2", native=False)[0]):
        call.inputs[0][:] = [0.5, 0.0, -0.5]
        call.inputs[1][:] = np.arange(6.0)           # column-major 2×3
        call.run()
        assert np.allclose(call.outputs[0], 2 * np.sin([0.5, 0.0, -0.5]), rtol=1e-15)
        M = np.arange(6.0).reshape(3, 2).T
        assert np.allclose(call.outputs[1], M @ np.array([0.5, 0.0, -0.5]), rtol=1e-15)


def test_no_compiler_falls_back_to_the_interpreted_path(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "compiler", lambda: None)
    (call,) = native.compile_functions([_fun()], "t3")
    assert not call.compiled and not list(tmp_path.glob("*.so"))
    y, z = call([0.1, 0.2, 0.3], np.ones((2, 3)))
    assert np.allclose(z, [0.6, 0.6])


def test_env_switch_disables_compilation(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    monkeypatch.setenv("PNEUMAOPT_NATIVE", "0")
    (call,) = native.compile_functions([_fun()], "t4")
    assert not call.compiled


def test_compiler_failure_warns_and_falls_back(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'cc: fatal error: out of memory' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setattr(native, "compiler", lambda: str(broken))
    with pytest.warns(RuntimeWarning, match="out of memory"):
        (call,) = native.compile_functions([_fun()], "t5")
    assert not call.compiled


def test_the_cache_key_covers_the_compiler_flags(tmp_path, monkeypatch):
    """A library built with other flags (the search's -O3 ...) is another file, never the -O2 one reused."""
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    if native.compiler() is None:
        pytest.skip("no C compiler on this machine")
    src = "double twice(double x) { return 2.0 * x; }\n"
    a = native._build(src, "t9")
    b = native._build(src, "t9", native.CFLAGS + ("-fno-math-errno",))
    assert a is not None and b is not None and a != b
    assert native._build(src, "t9") == a and len(list(tmp_path.glob("t9_*.so"))) == 2


def test_the_search_isa_level_needs_every_x86_64_v3_feature(monkeypatch):
    """-march=x86-64-v3 only where /proc/cpuinfo lists all its features: one missing (AVX2) gives portable flags."""
    full = " ".join(sorted(native.X86_64_V3))
    monkeypatch.setattr(native.platform, "machine", lambda: "x86_64")
    for flags, expected in ((full + " sse2", ("-march=x86-64-v3",)), (full.replace("avx2", "sse2"), ())):
        monkeypatch.setattr(native.Path, "read_text", lambda self, _f=flags: f"processor\t: 0\nflags\t\t: {_f}\n")
        assert native.isa_flags.__wrapped__() == expected
    monkeypatch.setattr(native.platform, "machine", lambda: "aarch64")
    assert native.isa_flags.__wrapped__() == ()


def test_builders_of_one_library_at_once_compile_it_once(tmp_path, monkeypatch):
    """Two builders of the same library at the same time (as test workers or process pools are): the
    second waits on the library's lock and takes the first one's file; the compiler runs once."""
    import threading

    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path / "cache"))
    real = native.compiler()
    if real is None:
        pytest.skip("no C compiler on this machine")
    log = tmp_path / "runs"
    slow = tmp_path / "slow-cc"   # records each run and takes long enough for the builds to overlap
    slow.write_text(f"#!/bin/sh\necho run >> {log}\nsleep 0.5\nexec {real} \"$@\"\n")
    slow.chmod(0o755)
    monkeypatch.setattr(native, "compiler", lambda: str(slow))
    src = "double thrice(double x) { return 3.0 * x; }\n"
    paths = []
    threads = [threading.Thread(target=lambda: paths.append(native._build(src, "t10"))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(paths) == 2 and paths[0] == paths[1] and paths[0].is_file()
    assert log.read_text().split() == ["run"]


def test_the_same_functions_are_generated_once_per_process(tmp_path, monkeypatch):
    """Asking again for the same function objects loads nothing anew (no source generated); each call
    still gets callables with their own buffers.  Other objects of the same content reuse the file."""
    monkeypatch.setenv("PNEUMAOPT_CACHE", str(tmp_path))
    if native.compiler() is None:
        pytest.skip("no C compiler on this machine")
    f = _fun(5.0)
    (a,) = native.compile_functions([f], "t11")
    generated = []
    real_generate = native.generate_source
    monkeypatch.setattr(native, "generate_source", lambda fs, tag: generated.append(tag) or real_generate(fs, tag))
    (b,) = native.compile_functions([f], "t11")
    assert generated == [] and b.compiled and b is not a and b.inputs[0] is not a.inputs[0]
    x, M = np.array([0.3, 0.2, 0.1]), np.ones((2, 3))
    assert np.array_equal(a(x, M)[0], b(x, M)[0])
    (c,) = native.compile_functions([_fun(5.0)], "t11")   # equal content, other objects: generated, not rebuilt
    assert generated == ["t11"] and c.compiled and len(list(tmp_path.glob("t11_*.so"))) == 1
