"""SSP 1.0 system files: write a :class:`SystemSpec` as ``.ssd`` / ``.ssp``, and read one back.

The written SystemStructure.ssd is accepted unchanged by fmpy's ``read_ssd``
(schema-validated), libcosim (``CosimExecution.from_ssp_file``) and Ecos (ecospy and the
``ecos`` CLI); tests/test_cross_tool.py runs it in all of them. What each needs:

- libcosim reads the XML with literal prefixes: the elements must be written as ``ssd:``,
  ``ssc:``, ``ssv:`` (and ``osp:``), which the registered namespace prefixes guarantee; every
  connector needs a type element (``<ssc:Real/>``); it applies each component's first
  ParameterSet by itself.
- Ecos wants ``version="1.0"`` on the root and applies a parameter set only when asked for it
  by name (``init(parameter_set=...)``, CLI ``--parameterSet``): every component's set is
  named :data:`PARAMETER_SET`, so one name applies them all.
- fmpy validates against the SSP 1.0 schema: DefaultExperiment annotations go in
  ``ssd:Annotations`` (not ``ssc:Annotations``).

Parameter values are inline ``ssv:ParameterSet``s in each component's ParameterBindings. SSP
1.0 has no attribute for the communication step: it is written twice in DefaultExperiment
annotations, as libcosim's ``osp:FixedStepAlgorithm baseStepSize`` (libcosim then needs no
step argument) and as the project's own ``Master stepSize``; the stop time is ``stopTime``.

The reader understands what the writer writes plus what other tools commonly write:
components with ``source``, connectors, connections, inline parameter values, and
DefaultExperiment (with either step annotation); it refuses what it cannot honour (parameter
files, sub-systems, connection transformations) with a message instead of ignoring it.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from cosim.runtime import scratch
from cosim.runtime.fmu import read_description
from cosim.runtime.system import (
    ComponentSpec,
    Connection,
    InvalidSystem,
    SystemSpec,
    check_structure,
)

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
NS = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP}
ANNOTATION_TYPE = "org.softarm-cosim.runtime.master"
#: libcosim's annotation type: its fixed-step algorithm reads the step from it.
OSP_ANNOTATION_TYPE = "com.opensimulationplatform"
#: The name of every component's ParameterSet (Ecos applies a set only when asked by name).
PARAMETER_SET = "parameters"
for prefix, uri in NS.items():
    ET.register_namespace(prefix, uri)


class SSPError(ValueError):
    """A system file the master cannot run, with the reason."""


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _format(value) -> tuple[str, str]:
    if isinstance(value, bool):
        return "Boolean", "true" if value else "false"
    if isinstance(value, int):
        return "Integer", str(value)
    return "Real", repr(float(value))


def _connector_types(system: SystemSpec, fmu_dir: Path) -> dict[tuple[str, str], str]:
    types = {}
    for comp in system.components:
        md = read_description(system.fmu_path(comp, fmu_dir))
        for v in md.modelVariables:
            types[(comp.name, v.name)] = (v.causality, v.type)
    return types


def ssd_xml(system: SystemSpec, fmu_dir: str | Path, source_prefix: str = "resources/") -> str:
    """The SystemStructure.ssd text of ``system``; FMU sources are ``source_prefix + file``."""
    fmu_dir = Path(fmu_dir)
    types = _connector_types(system, fmu_dir)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=system.name)
    sys_el = ET.SubElement(root, _q("ssd", "System"), name=system.name)
    if system.description:
        sys_el.set("description", system.description)
    elements = ET.SubElement(sys_el, _q("ssd", "Elements"))
    used: dict[str, list[str]] = {c.name: [] for c in system.components}
    for con in system.connections:
        used[con.source].append(con.output)
        used[con.target].append(con.input)
    for comp in system.components:
        fmu = system.fmu_path(comp, fmu_dir)
        el = ET.SubElement(elements, _q("ssd", "Component"), name=comp.name,
                           type="application/x-fmu-sharedlibrary", source=source_prefix + fmu.name)
        connectors = ET.SubElement(el, _q("ssd", "Connectors"))
        names = list(dict.fromkeys(used[comp.name] + list(comp.parameters)))
        for name in names:
            if (comp.name, name) not in types:
                raise SSPError(f"{comp.name}: {fmu.name} has no variable {name!r}")
            causality, type_ = types[(comp.name, name)]
            kind = {"input": "input", "output": "output"}.get(causality, "parameter")
            c = ET.SubElement(connectors, _q("ssd", "Connector"), name=name, kind=kind)
            ET.SubElement(c, _q("ssc", type_))
        if comp.parameters:
            bindings = ET.SubElement(el, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, _q("ssv", "ParameterSet"), version="1.0",
                                 name=PARAMETER_SET)
            params = ET.SubElement(pset, _q("ssv", "Parameters"))
            for name, value in comp.parameters.items():
                type_, text = _format(value)
                p = ET.SubElement(params, _q("ssv", "Parameter"), name=name)
                ET.SubElement(p, _q("ssv", type_), value=text)
    cons = ET.SubElement(sys_el, _q("ssd", "Connections"))
    for con in system.connections:
        ET.SubElement(cons, _q("ssd", "Connection"), startElement=con.source,
                      startConnector=con.output, endElement=con.target, endConnector=con.input)
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                               startTime=repr(system.start_time), stopTime=repr(system.stop_time))
    annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
    osp = ET.SubElement(annotations, _q("ssc", "Annotation"), type=OSP_ANNOTATION_TYPE)
    algorithm = ET.SubElement(osp, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(system.step))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), type=ANNOTATION_TYPE)
    ET.SubElement(annotation, "Master", stepSize=repr(system.step))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode")


def write_ssp(system: SystemSpec, fmu_dir: str | Path, path: str | Path,
              embed_parameters: bool = False) -> Path:
    """Write ``path`` (.ssp: a zip with SystemStructure.ssd and resources/<FMU>.fmu).

    ``embed_parameters``: the archive's FMUs are copies carrying each component's parameter
    values as their start values (``cosim.runtime.startvalues``), so hosts that ignore the
    ParameterBindings (fmpy's ``simulate_ssp``) run the same loop; the bindings stay."""
    if embed_parameters:
        from cosim.runtime.startvalues import embed_parameters as embed

        with tempfile.TemporaryDirectory(prefix="softarm_embed_") as work:
            return write_ssp(embed(system, fmu_dir, work), fmu_dir, path)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    xml = ssd_xml(system, fmu_dir)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", xml)
        for fmu in dict.fromkeys(system.fmu_path(c, fmu_dir) for c in system.components):
            z.write(fmu, "resources/" + fmu.name)
    return path


def write_ssd(system: SystemSpec, fmu_dir: str | Path, path: str | Path) -> Path:
    """Write a bare .ssd whose FMU sources are relative to the .ssd's folder."""
    path = Path(path)
    fmu_dir = Path(fmu_dir).resolve()
    rel = Path(shutil.os.path.relpath(fmu_dir, path.parent.resolve()))
    path.write_text(ssd_xml(system, fmu_dir, source_prefix=rel.as_posix().rstrip("/") + "/"))
    return path


_BOOLEAN_TEXT = {"true": True, "1": True, "false": False, "0": False}


def _parse_value(el: ET.Element, where: str):
    """The Python value of an ssv:Parameter: float, int or bool by its type element.

    Text that is not a value of the stated type is refused (``seed`` written as
    ``Integer value="2.7"`` is not read as 2), naming the parameter and the text."""
    for type_ in ("Real", "Integer", "Boolean"):
        v = el.find(f"ssv:{type_}", NS)
        if v is None:
            continue
        text = v.get("value")
        if text is None:
            raise SSPError(f"{where}: the {type_} value has no 'value' attribute")
        try:
            if type_ == "Real":
                return float(text)
            if type_ == "Integer":
                return int(text.strip())
            return _BOOLEAN_TEXT[text.strip()]
        except (ValueError, KeyError):
            raise SSPError(f"{where} = {text!r} is not a valid {type_} value") from None
    raise SSPError(f"{where}: only Real, Integer and Boolean parameter values are supported")


def _number(el: ET.Element, attribute: str, default: float, where: str) -> float:
    """A finite number from an XML attribute (DefaultExperiment times, step sizes)."""
    text = el.get(attribute)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise SSPError(f"{where} {attribute} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise SSPError(f"{where} {attribute} = {text!r} must be a finite number")
    return value


def _archive_ssd(path: Path) -> tuple[zipfile.ZipFile, bytes]:
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise SSPError(f"{path}: not a valid .ssp archive ({exc})") from None
    if "SystemStructure.ssd" not in archive.namelist():
        archive.close()
        raise SSPError(f"{path}: no SystemStructure.ssd in the archive")
    try:
        return archive, scratch.read_member(archive, "SystemStructure.ssd", str(path))
    except (scratch.ArchiveError, zipfile.BadZipFile, EOFError) as exc:
        archive.close()
        raise SSPError(f"{path}: SystemStructure.ssd cannot be read ({exc})") from None


def _source_member(source: str, where: str) -> str:
    """An .ssd ``source`` as the archive member it names (relative, inside the archive)."""
    name = source[2:] if source.startswith("./") else source
    try:
        return str(scratch.member_path(name, where))
    except scratch.ArchiveError as exc:
        raise SSPError(str(exc)) from None


def read_system(path: str | Path) -> tuple[SystemSpec, Path]:
    """Read an .ssp archive or an .ssd file.

    Of an archive only SystemStructure.ssd (at most ``scratch.MAX_SSD_BYTES``) and the FMUs
    its components reference are extracted (at most ``scratch.MAX_EXTRACTED_BYTES`` in
    all), into a scratch folder that is removed when the process exits. Returns the system
    (component FMU paths absolute) and the folder it was read from. SSPError names the file
    and the culprit: component, parameter, attribute or member.
    """
    path = Path(path)
    if not path.is_file():
        raise SSPError(f"system file not found: {path}")
    archive = None
    if zipfile.is_zipfile(path):
        archive, text = _archive_ssd(path)
        where = f"{path}: SystemStructure.ssd"
    else:
        if path.stat().st_size > scratch.MAX_SSD_BYTES:
            raise SSPError(f"{path}: larger than the limit of {scratch.MAX_SSD_BYTES} bytes")
        text, where = path.read_bytes(), str(path)
    try:
        with archive if archive is not None else contextlib.nullcontext():
            spec, sources = _parse_ssd(text, where)
            if archive is None:
                base = path.parent
            else:
                members = {}
                for comp, source in sources.items():
                    member = _source_member(source, f"{where}: component {comp!r}")
                    if member not in archive.namelist():
                        raise SSPError(f"{where}: component {comp!r}: source {source!r} is "
                                       "not in the archive")
                    members[comp] = member
                base = scratch.make_dir("softarm_ssp_")
                try:
                    scratch.extract(path, base, sorted(set(members.values())))
                except scratch.ArchiveError as exc:
                    scratch.remove(base)
                    raise SSPError(str(exc)) from None
                sources = members
    except zipfile.BadZipFile as exc:
        raise SSPError(f"{path}: corrupt archive ({exc})") from None
    for comp in spec.components:
        comp.fmu = str((base / sources[comp.name]).resolve())
    return spec, base


def _parse_ssd(text: bytes, where: str) -> tuple[SystemSpec, dict[str, str]]:
    """The system of an .ssd text (component FMUs still unresolved) and each component's
    ``source``."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise SSPError(f"{where}: not valid XML: {exc}") from None
    system = root.find("ssd:System", NS)
    if system is None:
        raise SSPError(f"{where}: no ssd:System element")
    components, sources = [], {}
    for el in system.findall("ssd:Elements/*", NS):
        if el.tag != _q("ssd", "Component"):
            raise SSPError(f"{where}: element {el.tag} (sub-systems are not supported)")
        name, source = el.get("name"), el.get("source")
        if not name:
            raise SSPError(f"{where}: a component has no name")
        if name in sources:
            raise SSPError(f"{where}: two components are named {name!r}")
        if not source:
            raise SSPError(f"{where}: component {name!r} has no source (the FMU it "
                           "instantiates)")
        sources[name] = source
        params: dict = {}
        for binding in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            if binding.get("source"):
                raise SSPError(f"{where}: {name}: parameter files ({binding.get('source')}) "
                               "are not supported; inline the values")
            prefix = binding.get("prefix", "")
            for p in binding.findall("ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/"
                                     "ssv:Parameter", NS):
                key = prefix + (p.get("name") or "")
                if key in params:
                    raise SSPError(f"{where}: parameter {name}.{key} is given twice")
                params[key] = _parse_value(p, f"{where}: parameter {name}.{key}")
        components.append(ComponentSpec(name, source, params))
    connections = []
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        if len(c):
            raise SSPError(f"{where}: connection {c.get('startElement')}."
                           f"{c.get('startConnector')} carries a transformation, which the "
                           "master does not apply")
        if c.get("startElement") is None or c.get("endElement") is None:
            raise SSPError(f"{where}: connections to the system's own connectors are not "
                           "supported")
        connections.append(Connection(c.get("startElement"), c.get("startConnector"),
                                      c.get("endElement"), c.get("endConnector")))
    spec = SystemSpec(root.get("name") or system.get("name"), components, connections,
                      description=system.get("description", ""))
    try:
        check_structure(spec)
    except InvalidSystem as exc:
        raise SSPError(f"{where}: {exc}") from None
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is not None:
        label = f"{where}: DefaultExperiment"
        spec.start_time = _number(experiment, "startTime", spec.start_time, label)
        spec.stop_time = _number(experiment, "stopTime", spec.stop_time, label)
        # the project's own annotation wins over libcosim's; "ssc:Annotations" is what
        # earlier versions of the writer wrote (not schema-valid there)
        annotations = (experiment.findall("ssd:Annotations/ssc:Annotation", NS)
                       + experiment.findall("ssc:Annotations/ssc:Annotation", NS))
        for a in sorted(annotations, key=lambda a: a.get("type") == ANNOTATION_TYPE):
            if a.get("type") == ANNOTATION_TYPE and a.find("Master") is not None:
                spec.step = _number(a.find("Master"), "stepSize", spec.step,
                                    f"{where}: Master annotation")
            elif a.get("type") == OSP_ANNOTATION_TYPE:
                fixed = a.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
                if fixed is not None and fixed.get("baseStepSize"):
                    spec.step = _number(fixed, "baseStepSize", spec.step,
                                        f"{where}: FixedStepAlgorithm")
        if not spec.step > 0:
            raise SSPError(f"{where}: the communication step {spec.step!r} must be > 0")
    return spec, sources
