"""The status shim's decoding of fmuResourceLocation, with the Windows rules too (issue #21.6).

The win64 binary cannot run here, so its decoder is tested two ways:

- the shim's own source compiled for Linux with ``SOFTARM_WINDOWS_PATHS=1`` (the rules the
  win64 build uses: drive letters, UNC paths) and with ``=0`` (Linux's), called by a small C
  driver on URIs of folders that exist. A Windows drive path such as ``Z:/data/...`` is, on
  Linux, a relative path: the driver runs in a folder holding a ``Z:`` folder, so the real
  file checks find exactly the folders Windows would;
- the real win64 DLL of a built FMU, loaded by a host cross-compiled with mingw-w64 and run
  under Wine (``Z:`` is this machine's root there), when Wine is installed. The resource
  location is decoded and checked before Python is looked for, so with no Windows Python
  here the furthest an FMU gets is the "no usable Python" line: reaching it shows that the
  location was accepted.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import warnings
import zipfile
from pathlib import Path

import pytest

from cosim.runtime.build import SHIM_SOURCE, c_compiler, linux64, mingw_compiler

pytestmark = pytest.mark.skipif(not linux64() or c_compiler() is None,
                                reason="needs a C compiler on linux64")

DRIVER = r"""
/* For each URI argument: "ok <folder>" or "no <why>" from the shim's resource_folder(). */
#include "fmi_shim.c"

int main(int argc, char **argv)
{
    for (int i = 1; i < argc; i++) {
        char folder[4096], why[6000];
        if (resource_folder(argv[i], folder, sizeof folder, why, sizeof why))
            printf("ok %s\n", folder);
        else
            printf("no %s\n", why);
    }
    return 0;
}
"""

RESOURCES = "SoftArmPlant/resources"


def _driver(tmp_path: Path, windows: bool) -> Path:
    source = tmp_path / "uri_driver.c"
    source.write_text(DRIVER)
    exe = tmp_path / f"uri_driver_{int(windows)}"
    subprocess.run([c_compiler(), "-O0", f"-I{SHIM_SOURCE.parent}",
                    f"-DSOFTARM_WINDOWS_PATHS={int(windows)}", "-o", str(exe), str(source),
                    "-ldl", "-lm", "-pthread"], check=True, capture_output=True, text=True)
    return exe


def _folders(root: Path, *paths: str) -> None:
    for path in paths:
        (root / path / RESOURCES).mkdir(parents=True)
        (root / path / RESOURCES / "slavemodule.txt").write_text("Plant\n")


def _decode(exe: Path, cwd: Path, *uris: str) -> list[str]:
    result = subprocess.run([str(exe), *uris], cwd=cwd, capture_output=True, text=True,
                            check=True, timeout=30)
    return result.stdout.splitlines()


def _missing(location: str, shown: str) -> str:
    return (f"no fmuResourceLocation '{location}' is not a folder holding the FMU's "
            f"resources (no slavemodule.txt in '{shown}')")


def test_windows_rules_decode_drive_paths_literal_percent_and_escapes(tmp_path):
    root = tmp_path / "root"
    _folders(root, "Z:/data/100%", "Z:/raw/%41", "Z:/sp ace+")
    exe = _driver(tmp_path, windows=True)
    here = f"Z:/data/100%/{RESOURCES}"
    cases = {
        f"file:///{here}": here,                                          # a literal '%'
        f"file:///Z:/data/100%25/{RESOURCES}": here,                      # ... encoded
        f"file:/{here}": here,
        f"file://localhost/{here}": here,
        here: here,                                                       # a plain path
        f"file:///Z:/sp%20ace%2B/{RESOURCES}": f"Z:/sp ace+/{RESOURCES}",
        f"file:///Z%3A/data/100%/{RESOURCES}": here,                       # "Z:" encoded
        # "%41" decodes to "A", which does not exist: the text as given does
        f"file:///Z:/raw/%41/{RESOURCES}": f"Z:/raw/%41/{RESOURCES}",
    }
    assert _decode(exe, root, *cases) == [f"ok {folder}" for folder in cases.values()]
    missing = {"file:///Z:/nothing/resources": "Z:/nothing/resources",
               "file://server/share/resources": "//server/share/resources",  # UNC
               "file:///Z:/100%/resources": "Z:/100%/resources"}
    assert _decode(exe, root, *missing) == [_missing(u, p) for u, p in missing.items()]


def test_linux_rules_decode_the_same_way(tmp_path):
    root = tmp_path / "root"
    _folders(root, "data/100%", "raw/%41")
    exe = _driver(tmp_path, windows=False)
    base = str(root)
    here = f"{base}/data/100%/{RESOURCES}"
    cases = {
        f"file://{here}": here,
        f"file://{base}/data/100%25/{RESOURCES}": here,
        f"file:{here}": here,
        f"file://localhost{here}": here,
        f"file://host{here}": here,  # Linux drops the host
        here: here,
        f"file://{base}/raw/%41/{RESOURCES}": f"{base}/raw/%41/{RESOURCES}",
    }
    assert _decode(exe, root, *cases) == [f"ok {folder}" for folder in cases.values()]
    # a drive path means nothing on Linux: /Z:/... is looked for as it is
    assert _decode(exe, root, "file:///Z:/data/100%/resources") == [
        _missing("file:///Z:/data/100%/resources", "/Z:/data/100%/resources")]


# ---------------------------------------------------------------- the real DLL under Wine

WINE = shutil.which("wine64") or next((str(p) for p in [Path("/usr/lib/wine/wine64")]
                                       if p.is_file()), None)

WINE_HOST = r"""
/* A minimal FMI 2.0 host for Wine: argv[1] the FMU's DLL, argv[2] fmuGUID, argv[3]
 * fmuResourceLocation (wide argv, passed on as UTF-8); prints each log line. */
#include <windows.h>
#include <stdio.h>

typedef void (*Logger)(void *, const char *, int, const char *, const char *, ...);
typedef struct { Logger logger; void *allocate, *free, *step_finished, *environment; } Callbacks;
typedef void *(*Instantiate)(const char *, int, const char *, const char *, const Callbacks *,
                             int, int);

static void log_line(void *env, const char *instance, int status, const char *category,
                     const char *message, ...)
{
    (void)env, (void)instance, (void)category;
    printf("log %d %s\n", status, message);
    fflush(stdout);
}

static char *utf8(const wchar_t *wide)
{
    static char buffers[3][4096];
    static int next = 0;
    char *out = buffers[next++ % 3];
    WideCharToMultiByte(CP_UTF8, 0, wide, -1, out, 4096, NULL, NULL);
    return out;
}

int wmain(int argc, wchar_t **argv)
{
    if (argc != 4) return 2;
    HMODULE dll = LoadLibraryW(argv[1]);
    if (!dll) { printf("LoadLibrary failed: %lu\n", GetLastError()); return 1; }
    Instantiate instantiate = (Instantiate)(void *)GetProcAddress(dll, "fmi2Instantiate");
    Callbacks callbacks = {log_line, NULL, NULL, NULL, NULL};
    void *c = instantiate("wine", 1, utf8(argv[2]), utf8(argv[3]), &callbacks, 0, 0);
    printf("instance %s\n", c ? "made" : "NULL");
    return 0;
}
"""


@pytest.fixture(scope="module")
def wine(tmp_path_factory):
    """(wine64, the environment with a fresh prefix, the host .exe)."""
    if WINE is None or mingw_compiler() is None:
        pytest.skip("needs wine64 and mingw-w64")
    work = tmp_path_factory.mktemp("wine")
    source = work / "host.c"
    source.write_text(WINE_HOST)
    exe = work / "host.exe"
    subprocess.run([mingw_compiler(), "-municode", "-O2", "-o", str(exe), str(source)],
                   check=True, capture_output=True, text=True)
    # Wine's own temporary files in the test's folder, not the run's TMPDIR (which must be
    # empty at the end), and its server stopped after the module. WINEDEBUG=-all silences
    # the debug channels only: the loader's own failures still reach stderr.
    (work / "tmp").mkdir()
    env = dict(os.environ, WINEDEBUG="-all", TMPDIR=str(work / "tmp"))
    server = shutil.which("wineserver") or str(Path(WINE).with_name("wineserver"))
    # wineboot marks a new prefix up to date before wine.inf's install fills system32, so a
    # boot whose install did not run leaves a prefix no program starts in, for good ("could
    # not load kernel32.dll", nothing on stdout: seen once in a full run, under 'fin al+ñ',
    # never in 200 boots since). Then a second prefix is booted, with a warning; two such
    # boots fail the module with Wine's words.
    failed = []
    for prefix in (work / "prefix", work / "prefix2"):
        env["WINEPREFIX"] = str(prefix)
        boot = subprocess.run([WINE, "wineboot", "--init"], env=env, capture_output=True,
                              text=True, timeout=300)
        if (prefix / "drive_c" / "windows" / "system32" / "kernel32.dll").is_file():
            break
        subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60)
        failed.append(f"wineboot --init in '{prefix}' left no kernel32.dll in system32 "
                      f"(exit {boot.returncode}); its stderr:\n{boot.stderr}")
    else:
        pytest.fail("\n".join(failed))
    if failed:
        warnings.warn(failed[0], stacklevel=1)
    yield WINE, env, exe
    subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60)


def _run_wine(wine, dll: Path, guid: str, location: str) -> tuple[list[str], str]:
    """The host's lines, and Wine's exit code and stderr for the assertions' messages."""
    program, env, exe = wine
    result = subprocess.run([program, str(exe), "Z:" + str(dll), guid, location], env=env,
                            capture_output=True, text=True, timeout=120)
    said = f"wine exit {result.returncode}; its stderr:\n{result.stderr}"
    return [line for line in result.stdout.splitlines() if line], said


def _charset(env: dict) -> str:
    """The character set of the locale that env selects: Wine's for unix paths and argv."""
    return subprocess.run(["locale", "charmap"], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


@pytest.mark.slow  # the quick subset stays under 2 minutes
def test_the_win64_dll_accepts_a_literal_percent_under_wine(wine, built_fmus, tmp_path):
    fmu = built_fmus / "SoftArmPlant.fmu"
    folder = tmp_path / "data" / "100%" / "SoftArmPlant"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
        guid = z.read("modelDescription.xml").decode().split('guid="', 1)[1].split('"', 1)[0]
    dll = folder / "binaries" / "win64" / "SoftArmPlant.dll"
    resources = f"Z:{folder}/resources"
    # Wine reads unix paths and argv in the locale's character set: outside UTF-8 it cannot
    # name a non-ASCII folder (under C each byte keeps its low seven bits, 'ñ' becomes "C1")
    charset = _charset(wine[1])
    if not str(folder).isascii() and charset != "UTF-8":
        pytest.skip(f"Wine reads unix paths in the locale's character set, {charset}, which "
                    f"cannot hold the non-ASCII '{folder}': run under a UTF-8 locale")
    # past the location the shim looks for Python; under a folder that is not ASCII (a
    # TMPDIR such as the README's 'aw k+é' check) it refuses the path first, for pythonfmu's
    # Windows library, quoting the decoded folder ('%' doubled for the host's printf)
    if str(folder).isascii():
        past_location = ("log 3 fmi2Instantiate: no usable Python for this FMU, which needs "
                         "CPython 3.")
    else:
        past_location = (f"log 3 fmi2Instantiate: pythonfmu's Windows library cannot load an "
                         f"FMU from 'Z:{folder.as_posix()}/resources'".replace("%", "%%"))
    for location in (f"file:///{resources}", f"file:///{resources}".replace("100%", "100%25")):
        lines, said = _run_wine(wine, dll, guid, location)
        assert lines and lines[-1] == "instance NULL", f"{lines}\n{said}"
        assert len(lines) == 2 and lines[0].startswith(past_location), f"{lines}\n{said}"
    # the GUID is checked before Python too (after the folder's ASCII check)
    lines, said = _run_wine(wine, dll, "{wrong}", f"file:///{resources}")
    wrong_guid = (f"log 3 fmi2Instantiate: wrong GUID: the host passed fmuGUID '{{wrong}}', "
                  f"this FMU's GUID is '{guid}' (modelDescription.xml); nothing instantiated")
    assert len(lines) == 2 and lines[1] == "instance NULL", f"{lines}\n{said}"
    assert lines[0] == wrong_guid if str(folder).isascii() else lines[0].startswith(
        past_location), f"{lines}\n{said}"
