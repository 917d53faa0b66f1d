"""Shared helpers of the host-side hostile tests: broken system files, the CLI in a
subprocess (with a timeout, SIGINT restored), and /proc readings of a running child."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

from cosim.runtime.ssp import ssd_xml
from cosim.studies import scenarios

ROOT = Path(__file__).resolve().parents[2]
#: the worktree's code first, in the children too (the editable install may point elsewhere)
CHILD_PATH = os.pathsep.join([str(ROOT), str(ROOT / "components")])
TIMEOUT = 120  # s, for any child: a hang fails the test instead of the suite


def child_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=CHILD_PATH)
    env.update(extra)
    return env


def _restore_sigint() -> None:
    # a child of a non-interactive shell's background job inherits SIGINT ignored
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def softarm(*args: str, env: dict | None = None, timeout: float = TIMEOUT,
            cwd: str | Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m cosim.cli ARGS`` to completion (a hang raises TimeoutExpired)."""
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout,
                          env=env or child_env(), cwd=cwd or ROOT)


def start(*args: str, env: dict | None = None, new_session: bool = False) -> subprocess.Popen:
    """Start ``python -m cosim.cli ARGS`` in the background, SIGINT at its default."""
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env or child_env(), cwd=ROOT, preexec_fn=_restore_sigint,
                            start_new_session=new_session)


def wait_for(predicate, proc: subprocess.Popen, timeout: float = TIMEOUT,
             what: str = "condition") -> None:
    """Poll until ``predicate()``; fails if the child exits first or the timeout passes."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"child exited ({proc.returncode}) before {what}: {err}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def finish(proc: subprocess.Popen, timeout: float = TIMEOUT) -> tuple[int, str, str]:
    """(exit code, stdout, stderr); a child that does not exit in time is killed and fails."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError("the child hung after SIGINT") from None
    return proc.returncode, out, err


def vm_kb(pid: int, field: str = "VmRSS") -> int:
    """A memory figure of a live process from /proc (kB)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


# -- system files --------------------------------------------------------------------------
def loop_ssd(fmu_dir: Path, number: int = 4, controller: str = "adaptive_sigma") -> str:
    """The .ssd text of a study's loop, FMU sources absolute (into ``fmu_dir``)."""
    return ssd_xml(scenarios.system(number, controller), fmu_dir,
                   source_prefix=str(fmu_dir) + "/")


def write_archive(path: Path, ssd: str, members: dict[str, bytes | Path]) -> Path:
    """An .ssp: SystemStructure.ssd plus ``members`` (bytes, or a file to copy)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for name, content in members.items():
            if isinstance(content, Path):
                z.write(content, name)
            else:
                z.writestr(name, content)
    return path


def loop_archive(path: Path, fmu_dir: Path, replace: dict[str, bytes] | None = None,
                 extra: dict[str, bytes] | None = None, number: int = 1,
                 controller: str = "pdfl") -> Path:
    """A study loop's .ssp with FMUs under resources/; ``replace`` swaps some for bytes."""
    system = scenarios.system(number, controller)
    ssd = ssd_xml(system, fmu_dir)
    members: dict[str, bytes | Path] = {}
    for comp in system.components:
        name = f"resources/{comp.fmu}.fmu"
        members[name] = (replace or {}).get(name, fmu_dir / f"{comp.fmu}.fmu")
    members.update(extra or {})
    return write_archive(path, ssd, members)


def without_binaries(fmu: Path) -> bytes:
    """The bytes of a copy of ``fmu`` with its binaries/ folder left out."""
    import io

    buffer = io.BytesIO()
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(buffer, "w") as dst:
        for info in src.infolist():
            if not info.filename.startswith("binaries/"):
                dst.writestr(info, src.read(info))
    return buffer.getvalue()


def scratch_folders(tmpdir: Path) -> list[str]:
    """What a command left in its TMPDIR."""
    return sorted(p.name for p in tmpdir.iterdir())
