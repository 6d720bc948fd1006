"""Writes that never tear (pneumaopt.atomic): a killed writer or a full disk leaves the old file intact.

The kill test SIGKILLs a real writer (``write_log`` in a subprocess, its writes slowed down so that
the kill lands mid-write).  The disk-full tests (a) make ``os.write`` fail with ENOSPC after the
first chunk (always run) and (b) write onto a real 256 KiB tmpfs mounted in a private mount
namespace (``unshare -m``; skipped where the machine does not allow it).
"""
from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pneumaopt import atomic
from pneumaopt.cli import main
from pneumaopt.errors import OutputError
from pneumaopt.logs import read_log, write_log

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ROOT / "data" / "multistep_commands.csv"


def _columns(n: int, offset: float = 0.0) -> dict:
    t = np.arange(n) * 1e-3
    return {"t": t, "mode": np.where(np.arange(n) % 50 < 25, 1, 2),
            "y": 0.3 + offset + 0.01 * np.sin(t), "pa": 2e5 + 1e4 * np.cos(t), "pb": 3e5 + t}


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_write_text_replaces_whole_with_normal_permissions(tmp_path):
    target = tmp_path / "a.toml"
    old = os.umask(0o022)
    try:
        atomic.write_text(target, "x = 1\n")
        atomic.write_text(target, "x = 2\n")
    finally:
        os.umask(old)
    assert target.read_text() == "x = 2\n"
    assert (target.stat().st_mode & 0o777) == 0o644  # 0o666 less the umask, not mkstemp's 0o600
    assert _leftovers(tmp_path) == []


def test_write_through_a_symlink_keeps_the_link(tmp_path):
    real = tmp_path / "real.csv"
    real.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(real)
    atomic.write_text(link, "new\n")
    assert link.is_symlink() and real.read_text() == "new\n"


def test_error_in_the_block_removes_the_temporary_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "fig.png"
    target.write_bytes(b"old figure")
    with pytest.raises(RuntimeError):
        with atomic.replacing(target) as tmp:
            tmp.write_bytes(b"half a fig")
            raise RuntimeError("renderer crashed")
    assert target.read_bytes() == b"old figure"
    assert _leftovers(tmp_path) == []


def test_callback_that_hits_a_full_disk(tmp_path):
    target = tmp_path / "fig.png"
    target.write_bytes(b"old figure")
    with pytest.raises(OutputError) as err:
        with atomic.replacing(target) as tmp:
            tmp.write_bytes(b"part")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    msg = str(err.value)
    assert "\n" not in msg and str(target) in msg and "No space left on device" in msg
    assert "previous file is unchanged" in msg and "Free space" in msg
    assert target.read_bytes() == b"old figure" and _leftovers(tmp_path) == []


def test_disk_full_during_a_log_write_through_the_cli(tmp_path, capsys, monkeypatch):
    """``replay --out`` over an existing log while the disk fills up: exit 2, one line, old log intact."""
    out = tmp_path / "run.csv"
    assert main(["replay", "--plant", "qi2019", "--commands", str(COMMANDS), "--out", str(out)]) == 0
    good = out.read_bytes()
    capsys.readouterr()
    real_write = os.write
    written = {"n": 0}

    def full_disk(fd, data):
        if fd <= 2:  # the terminal / pytest's capture
            return real_write(fd, data)
        if written["n"] >= 4096:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = real_write(fd, bytes(data[:4096]))
        written["n"] += n
        return n

    monkeypatch.setattr(atomic.os, "write", full_disk)
    code = main(["replay", "--plant", "qi2019", "--commands", str(COMMANDS), "--seed", "3", "--sensors", "bench",
                 "--out", str(out)])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert str(out) in err and "No space left on device" in err and "previous file is unchanged" in err
    assert written["n"] >= 4096  # the write really started
    assert out.read_bytes() == good
    assert _leftovers(tmp_path) == []


_SLOW_WRITER = textwrap.dedent("""
    import os, sys, time
    import numpy as np
    from pneumaopt import atomic
    from pneumaopt.logs import write_log
    real_write = os.write
    def slow(fd, data):
        n = real_write(fd, bytes(data[:4096]))
        os.fsync(fd)
        print("writing", flush=True)   # the parent kills us after the first chunk is on disk
        time.sleep(0.2)
        return n
    atomic.os.write = slow
    n = int(sys.argv[2])
    t = np.arange(n) * 1e-3
    write_log(sys.argv[1], {"t": t, "mode": np.ones(n, dtype=int), "y": 0.1 + 0 * t, "pa": 1e5 + t, "pb": 2e5 + t})
    print("finished", flush=True)
""")


def test_sigkill_mid_write_leaves_the_old_log_intact(tmp_path):
    target = tmp_path / "bench.csv"
    write_log(target, _columns(200), meta={"run": "good"})
    good = target.read_bytes()
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_WRITER, str(target), "20000"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "writing", proc.stderr.read()
        partial = _leftovers(tmp_path)
        assert len(partial) == 1 and (tmp_path / partial[0]).stat().st_size > 0  # mid-write, really
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert target.read_bytes() == good
    log = read_log(target)
    assert log.meta["run"] == "good" and log.n == 200
    # what a killed writer leaves is hidden and not named like the file: no reader takes it for a log
    left = _leftovers(tmp_path)
    assert len(left) == 1 and left[0].startswith(".bench.csv.") and left[0].endswith(".tmp")
    assert sorted(p.name for p in tmp_path.glob("*.csv")) == ["bench.csv"]


_TMPFS_SCRIPT = textwrap.dedent("""
    import os, subprocess, sys
    mnt = sys.argv[1]
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", mnt], check=True)
    from pneumaopt.cli import main
    out = os.path.join(mnt, "run.csv")
    import numpy as np
    from pneumaopt.logs import write_log
    n = 300
    t = np.arange(n) * 1e-3
    write_log(out, {"t": t, "mode": np.ones(n, dtype=int), "y": 0.1 + 0 * t, "pa": 1e5 + t, "pb": 2e5 + t})
    good = open(out, "rb").read()
    code = main(["replay", "--plant", "qi2019", "--commands", sys.argv[2], "--out", out])
    same = open(out, "rb").read() == good
    left = [f for f in os.listdir(mnt) if f != "run.csv"]
    print(f"RESULT code={code} same={same} left={left}", flush=True)
""")


def test_disk_full_on_a_real_tmpfs(tmp_path):
    """A 256 KiB tmpfs cannot hold the replayed multistep log (~700 KB): the write fails, the old log stays."""
    if not sys.platform.startswith("linux") or shutil.which("unshare") is None:
        pytest.skip("needs Linux and unshare(1)")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    probe = subprocess.run(["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs '{mnt}'"],
                           capture_output=True)
    if probe.returncode != 0:
        pytest.skip("mounting a tmpfs in a private mount namespace is not permitted here")
    proc = subprocess.run(["unshare", "-m", sys.executable, "-c", _TMPFS_SCRIPT, str(mnt), str(COMMANDS)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    result = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    assert result, proc.stderr
    assert result[0] == "RESULT code=2 same=True left=[]", proc.stdout + proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "previous file is unchanged" in err[0]
