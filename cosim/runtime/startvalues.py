"""Parameter values built into FMU copies, for hosts that ignore SSP ParameterSets.

fmpy's ``simulate_ssp`` and fmu-manipulation-toolbox's container read an SSP's connections
but not its ParameterBindings, so they silently run every FMU with its defaults (study 1 with
the plant's hysteresis on). :func:`with_start_values` writes a copy of an FMU whose
modelDescription.xml carries other start values; the project's FMUs start from the start
values of their own modelDescription.xml (``BlockSlave._xml_start``), so the copy runs with
them without any host setting anything. :func:`embed_parameters` does that for every
component of a system that has parameter values.

The copy gets a new GUID (derived from the original one and the values): FMI 2.0 ties the
GUID to the XML's content, and an FMU state of the original is then refused by the copy. The
build's record of the GUID in ``resources/softarm_host.txt`` (what the binary checks
fmuGUID against when a host extracts no modelDescription.xml) gets the new one too.
"""

from __future__ import annotations

import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import replace
from pathlib import Path

from cosim.runtime.build import HOST_FILE, record_guid
from cosim.runtime.system import SystemSpec

DESCRIPTION = "modelDescription.xml"


class StartValueError(ValueError):
    """A value that the FMU's modelDescription cannot take (the message names it)."""


def start_text(value: float | int | bool, type_: str, where: str) -> str:
    """``value`` as the start attribute of a variable of FMI type ``type_``."""
    if type_ == "Boolean":
        if not isinstance(value, bool):
            raise StartValueError(f"{where} is a Boolean, not {value!r}")
        return "true" if value else "false"
    if isinstance(value, bool):
        raise StartValueError(f"{where} is {'an' if type_ == 'Integer' else 'a'} {type_}, "
                              f"not the Boolean {value!r}")
    if type_ == "Integer":
        if not isinstance(value, int):
            raise StartValueError(f"{where} is an Integer, not {value!r}")
        return str(value)
    if type_ == "Real":
        return repr(float(value))  # exact: the FMU parses it back to the same double
    raise StartValueError(f"{where} is a {type_}: only Real, Integer and Boolean are supported")


def rewrite_description(xml: bytes, values: dict, where: str) -> bytes:
    """The modelDescription ``xml`` with the start values of ``values`` (name -> value) and
    a GUID derived from the old one and the values."""
    root = ET.fromstring(xml)
    found = {sv.get("name"): sv for sv in root.iter("ScalarVariable")}
    for name, value in values.items():
        sv = found.get(name)
        if sv is None:
            raise StartValueError(f"{where}: no variable {name!r}")
        if sv.get("causality") not in ("parameter", "input"):
            raise StartValueError(f"{where}: {name} is {sv.get('causality')}, not a parameter")
        sv[0].set("start", start_text(value, sv[0].tag, f"{where}: {name}"))
    old = root.get("guid") or ""
    key = repr((old, sorted((k, repr(v)) for k, v in values.items())))
    root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, key)) + "}")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def with_start_values(fmu: str | Path, values: dict, out: str | Path) -> Path:
    """Write a copy of ``fmu`` at ``out`` whose modelDescription start values are
    ``values``; StartValueError names a variable the FMU does not have or a wrong type."""
    fmu, out = Path(fmu), Path(out)
    with zipfile.ZipFile(fmu) as src:
        xml = rewrite_description(src.read(DESCRIPTION), values, fmu.name)
        guid = ET.fromstring(xml).get("guid")
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename == DESCRIPTION:
                    dst.writestr(DESCRIPTION, xml)
                elif info.filename == f"resources/{HOST_FILE}":
                    dst.writestr(info, record_guid(src.read(info.filename), guid))
                else:
                    dst.writestr(info, src.read(info.filename))
    return out


def embed_parameters(system: SystemSpec, fmu_dir: str | Path, work_dir: str | Path
                     ) -> SystemSpec:
    """``system`` with every component that has parameter values using a copy of its FMU
    (in ``work_dir``, named like the FMU, or ``<FMU>_<instance>.fmu`` when several
    components share it) that carries those values as start values."""
    work_dir = Path(work_dir)
    users: dict[Path, int] = {}
    for comp in system.components:
        path = system.fmu_path(comp, fmu_dir)
        users[path] = users.get(path, 0) + 1
    components = []
    for comp in system.components:
        path = system.fmu_path(comp, fmu_dir)
        if not comp.parameters:
            components.append(replace(comp, fmu=str(path)))
            continue
        name = path.name if users[path] == 1 else f"{path.stem}_{comp.name}.fmu"
        copy = with_start_values(path, comp.parameters, work_dir / name)
        components.append(replace(comp, fmu=str(copy)))
    return replace(system, components=components)


__all__ = ["with_start_values", "embed_parameters", "rewrite_description", "StartValueError"]
