"""SSP 1.0 export of the closed loop (plant + controller) for other FMI tools.

``export_ssp`` writes one ``.ssp`` archive::

    SystemStructure.ssd            the system: two components, their connectors, connections,
                                   units, DefaultExperiment (+ OSP base step annotation)
    resources/SpaceRobotPlant.fmu
    resources/FlexJointController.fmu
    resources/plant.ssv            parameter set "paper" of the plant (every parameter)
    resources/controller.ssv       parameter set "paper" of the controller (every parameter)

The file is written so that it runs unchanged in OSP libcosim (libcosimpy), ecos
(ecospy and the ``ecos`` CLI) and fmpy's SSP runner, and it validates against the
SSP 1.0 schemas shipped with fmpy. What each tool needs (their quirks):

* libcosim and ecos parse the XML by literal element names, so the prefixes must be
  exactly ``ssd:``, ``ssc:``, ``ssv:`` (and ``osp:``), not just the right namespaces.
* libcosim treats every child of ``ssd:Elements`` as a component (a flat list of
  ``ssd:Component``; no nested systems, no system-level connectors) and requires a
  type (``<ssc:Real/>``) on every connector.
* libcosim has no default step: it is taken from
  ``ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation[@type="com.opensimulationplatform"]
  /osp:Algorithm/osp:FixedStepAlgorithm/@baseStepSize`` unless given to
  ``CosimExecution.from_ssp_file(path, step_size_ns)``.
* Parameter sets are bound per component (``ssd:ParameterBinding source=...``) with
  bare variable names: libcosim and ecos resolve names relative to the component
  (libcosim applies the first set of each component by default; ecos applies sets
  only when their *name* is passed to ``init(parameter_set=...)`` / ``--parameterSet``,
  so both sets share the name ``paper``). fmpy ignores the SSD's bindings; it
  applies only a ParameterSet passed by the caller, with names ``component.variable``
  (see :func:`orchestrator.interop.hosts.fmpy_parameter_set`).
* fmpy wires every *input* connector to some connection (an unconnected input
  connector silently takes the previous input's source, or raises
  UnboundLocalError), so only connected inputs are declared as connectors (the
  plant's disturbance inputs d1, d2 are left out). All outputs are declared:
  fmpy records exactly the connectors.
* fmpy requires ``ssc:BaseUnit`` in every ``ssc:Unit``.
* All parameter values equal the FMUs' start values (the paper's settings) unless
  overridden, so a tool that applies no parameter set still runs the paper case.
"""
from __future__ import annotations

import datetime as _dt
import io
import math
import os
import tempfile
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from fmu_runtime import experiment
from orchestrator import values
from orchestrator.cosim.master import Slave, default_connections
from orchestrator.cosim.system import CONTROLLER, PLANT, fmu_paths, route_parameters, variable_catalogue
from orchestrator.errors import ConfigurationError

# the FMI versions of the FMUs an archive of ours may hold: it must run unchanged in
# libcosim (libcosimpy 0.0.6 imports FMI 1.0/2.0 only; an FMI 3.0 FMU crashes it) and in
# fmpy's SSP runner (FMU2Slave only); FMI 3.0 FMUs run in our master and in ecos instead
SSP_FMI_VERSIONS = ("2.0",)
SSP_FMI_NOTE = ("spacerobot's SSP archives hold FMI 2.0 FMUs: libcosim (libcosimpy 0.0.6) and "
                "fmpy's SSP runner import FMI 1.0/2.0 only; run FMI 3.0 FMUs with 'spacerobot "
                "simulate --fmi 3' or in ecos (README, 'FMI 3.0')")
SSD_NAME = "SystemStructure.ssd"
PARAMETER_SET = "paper"
SYSTEM_NAME = "SpaceRobotClosedLoop"
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_ANNOTATION = "com.opensimulationplatform"
FMU_MIME = "application/x-fmu-sharedlibrary"
_BASE_UNIT_KEYS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class ExportError(ConfigurationError):
    """The SSP archive could not be written (bad path, missing FMU, bad parameter)."""


# ---------------------------------------------------------------- helpers
def _a(**attrs) -> str:
    return "".join(f" {k}={quoteattr(str(v))}" for k, v in attrs.items() if v is not None)


def _format_value(var, value, key) -> tuple[str, str]:
    """(ssv element name, literal) for a parameter value of an FMU variable."""
    t = "Integer" if var.type == "Enumeration" else var.type
    if t not in values.FMI_TYPES:
        raise ExportError(f"parameter {key}: type {t} cannot be written to an SSV file")
    try:
        x = values.coerce(value, t, key)
    except ConfigurationError as exc:
        raise ExportError(str(exc)) from None
    if t == "Real":
        if not math.isfinite(x):
            raise ExportError(f"parameter {key}: must be finite, got {value!r}")
        return "Real", repr(x)
    if t == "Boolean":
        return "Boolean", "true" if x else "false"
    return t, str(x)


def _start_value(var):
    if var.start is None:
        return None
    if var.type == "Boolean":
        return values.to_bool(var.start, var.name)
    return var.start


def _units(slaves) -> dict:
    units = {}
    for s in slaves:
        for u in s.md.unitDefinitions or []:
            b = u.baseUnit
            base = {k: getattr(b, k) for k in _BASE_UNIT_KEYS} if b is not None else {}
            if b is not None:
                base["factor"], base["offset"] = b.factor, b.offset
            if u.name in units and units[u.name] != base:
                raise ExportError(f"unit {u.name!r} is defined differently by the two FMUs")
            units[u.name] = base
    return units


def _units_xml(units: dict, used: set, indent: str, tag: str) -> list[str]:
    names = [n for n in units if n in used]
    if not names:
        return []
    lines = [f"{indent}<{tag}:Units>"]
    for n in names:
        b = units[n]
        attrs = {k: b[k] for k in _BASE_UNIT_KEYS if b.get(k)}
        if b.get("factor", 1.0) != 1.0:
            attrs["factor"] = repr(float(b["factor"]))
        if b.get("offset", 0.0) != 0.0:
            attrs["offset"] = repr(float(b["offset"]))
        lines += [f"{indent}  <ssc:Unit{_a(name=n)}>",
                  f"{indent}    <ssc:BaseUnit{_a(**attrs)}/>",
                  f"{indent}  </ssc:Unit>"]
    lines.append(f"{indent}</{tag}:Units>")
    return lines


def _generation_attrs():
    stamp = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    return dict(generationTool="spacerobot export-ssp", generationDateAndTime=stamp.replace(
        "+00:00", "Z"))


# ---------------------------------------------------------------- documents
def ssv_document(component: str, values: list[tuple[str, str, str, str | None]], units: dict,
                 name: str = PARAMETER_SET) -> str:
    """A ParameterSet document; values are (variable, ssv type, literal, unit)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssv:ParameterSet xmlns:ssv="{NS["ssv"]}" xmlns:ssc="{NS["ssc"]}"'
             f'{_a(version="1.0", name=name, description=f"{name} settings of the {component} FMU")}>',
             "  <ssv:Parameters>"]
    used = set()
    for var, typ, lit, unit in values:
        attrs = {"value": lit}
        if typ == "Real" and unit and unit in units:
            attrs["unit"] = unit
            used.add(unit)
        lines += [f"    <ssv:Parameter{_a(name=var)}>",
                  f"      <ssv:{typ}{_a(**attrs)}/>",
                  "    </ssv:Parameter>"]
    lines.append("  </ssv:Parameters>")
    lines += _units_xml(units, used, "  ", "ssv")
    lines.append("</ssv:ParameterSet>")
    return "\n".join(lines) + "\n"


def ssd_document(slaves, connections, sources: dict, ssv_sources: dict, units: dict,
                 stop_time: float, step: float, description: str) -> str:
    connected_inputs = {(c.dst, c.dst_var) for c in connections}
    ns = " ".join(f'xmlns:{p}="{u}"' for p, u in NS.items() if p != "ssv")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f"<ssd:SystemStructureDescription {ns}"
             f"{_a(version='1.0', name=SYSTEM_NAME, **_generation_attrs())}>",
             f"  <ssd:System{_a(name=SYSTEM_NAME, description=description)}>",
             "    <ssd:Elements>"]
    used = set()
    for s in slaves:
        lines.append(f"      <ssd:Component{_a(name=s.name, type=FMU_MIME, source=sources[s.name])}>")
        lines.append("        <ssd:Connectors>")
        for v in s.md.modelVariables:
            if v.causality == "input" and (s.name, v.name) not in connected_inputs:
                continue                      # fmpy needs every input connector connected
            if v.causality not in ("input", "output") or v.type != "Real":
                continue
            unit = v.unit if v.unit in units else None
            if unit:
                used.add(unit)
            lines += [f"          <ssd:Connector{_a(name=v.name, kind=v.causality)}>",
                      f"            <ssc:Real{_a(unit=unit)}/>",
                      "          </ssd:Connector>"]
        lines.append("        </ssd:Connectors>")
        binding = _a(type="application/x-ssp-parameter-set", source=ssv_sources[s.name])
        lines += ["        <ssd:ParameterBindings>",
                  f"          <ssd:ParameterBinding{binding}/>",
                  "        </ssd:ParameterBindings>",
                  "      </ssd:Component>"]
    lines.append("    </ssd:Elements>")
    lines.append("    <ssd:Connections>")
    for c in connections:
        ends = _a(startElement=c.src, startConnector=c.src_var, endElement=c.dst,
                  endConnector=c.dst_var)
        lines.append(f"      <ssd:Connection{ends}/>")
    lines.append("    </ssd:Connections>")
    lines.append("  </ssd:System>")
    lines += _units_xml(units, used, "  ", "ssd")
    lines += [f"  <ssd:DefaultExperiment{_a(startTime='0.0', stopTime=repr(float(stop_time)))}>",
              "    <ssd:Annotations>",
              f"      <ssc:Annotation{_a(type=OSP_ANNOTATION)}>",
              "        <osp:Algorithm>",
              f"          <osp:FixedStepAlgorithm{_a(baseStepSize=repr(float(step)))}/>",
              "        </osp:Algorithm>",
              "      </ssc:Annotation>",
              "    </ssd:Annotations>",
              "  </ssd:DefaultExperiment>",
              "</ssd:SystemStructureDescription>"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- export
def export_ssp(out, build_dir, stop_time: float = experiment.STOP_TIME,
               step: float = experiment.STEP_SIZE,
               parameters: dict | None = None, fmus: dict | None = None) -> Path:
    """Write the closed loop as an SSP 1.0 archive at ``out``; returns its path.

    ``parameters`` overrides start values: {'plant.NAME' | 'controller.NAME' | NAME: value}
    (a bare NAME must be a parameter of exactly one FMU). ``fmus`` gives the FMU files
    ({'plant': path, 'controller': path}); default: those in ``build_dir``.
    Raises :class:`ExportError` (a ConfigurationError) for every bad input, and
    never leaves a partial archive behind.
    """
    out = Path(out)
    if out.suffix != ".ssp":
        raise ExportError(f"the archive name must end in .ssp (libcosim reads an archive only "
                          f"then), got {out}")
    if not (step > 0 and math.isfinite(step)):
        raise ExportError(f"step must be > 0 s, got {step!r}")
    if not (stop_time > 0 and math.isfinite(stop_time)):
        raise ExportError(f"stop time must be > 0 s, got {stop_time!r}")
    n = stop_time / step
    if abs(round(n) - n) > 1e-9 * max(1.0, n):
        raise ExportError(f"stop time {stop_time} s is not a multiple of the step {step} s")
    paths = dict(fmus or fmu_paths(build_dir))
    slaves = [Slave(PLANT, paths[PLANT]), Slave(CONTROLLER, paths[CONTROLLER])]
    for s in slaves:
        if s.api.version not in SSP_FMI_VERSIONS:
            raise ExportError(f"{s.name} FMU {s.path} is an FMI {s.api.version} FMU; "
                              f"{SSP_FMI_NOTE}")
    connections = default_connections(slaves)
    units = _units(slaves)

    starts = {s.name: {} for s in slaves}
    for s in slaves:
        for v in s.md.modelVariables:
            if v.causality == "parameter":
                start = _start_value(v)
                if start is not None:
                    starts[s.name][v.name] = start
    try:
        routed = route_parameters(parameters or {}, variable_catalogue(slaves))
    except ConfigurationError as exc:
        raise ExportError(str(exc)) from None
    for fmu, assigned in routed.items():
        starts[fmu].update(assigned)

    sources = {s.name: f"resources/{s.path.name}" for s in slaves}
    ssv_sources = {s.name: f"resources/{s.name}.ssv" for s in slaves}
    ssvs = {}
    for s in slaves:
        rows = []
        for var, value in starts[s.name].items():
            v = s.vars[var]
            typ, lit = _format_value(v, value, f"{s.name}.{var}")
            rows.append((var, typ, lit, v.unit))
        ssvs[s.name] = ssv_document(s.name, rows, units)
    desc = ("Free-floating flexible-joint space robot (SpaceRobotPlant) in closed loop with the "
            "adaptive RBF-NN + VDFC controller (FlexJointController), Zhou; connections by "
            "equal names.")
    ssd = ssd_document(slaves, connections, sources, ssv_sources, units, stop_time, step, desc)

    _write_archive(out, ssd, ssvs, ssv_sources, sources, slaves)
    return out


def _write_archive(out: Path, ssd: str, ssvs, ssv_sources, sources, slaves):
    if out.exists() and out.is_dir():
        raise ExportError(f"cannot write the SSP archive to {out}: it is a directory")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.exists():
        raise ExportError(f"cannot write the SSP archive to {out}: folder {parent} does not exist")
    if not parent.is_dir():
        raise ExportError(f"cannot write the SSP archive to {out}: {parent} is not a folder")
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=".spacerobot-", suffix=".ssp.part", dir=parent)
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(SSD_NAME, ssd)
            for s in slaves:
                z.write(s.path, sources[s.name])
                z.writestr(ssv_sources[s.name], ssvs[s.name])
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
        tmp = None
    except OSError as exc:
        raise ExportError(f"cannot write the SSP archive to {out}: "
                          f"{exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


# ---------------------------------------------------------------- validation
def validate_ssp(path) -> list[str]:
    """Problems of an SSP archive: SSP 1.0 schema (fmpy's XSDs) for the SSD and every
    bound SSV, fmpy's reader, the referenced FMUs, and connectors vs. the FMUs'
    variables (name, causality, type). Empty list: valid."""
    from fmpy import read_model_description
    from fmpy.ssp import ssd as fssd
    from lxml import etree

    from orchestrator.checks import archive_problems, fmu_archive

    path = Path(path)
    problems = []
    if not zipfile.is_zipfile(path):
        return [f"{path} is not a zip archive"]
    schema_dir = Path(fssd.__file__).parent / "schema"
    with zipfile.ZipFile(path) as z:
        unsafe = archive_problems(z, path, "SSP archive")   # before anything is read out
        if unsafe:
            return unsafe
        names = set(z.namelist())
        if SSD_NAME not in names:
            return [f"{SSD_NAME} is missing"]
        try:
            root = etree.fromstring(z.read(SSD_NAME))
        except etree.XMLSyntaxError as exc:
            return [f"{SSD_NAME} is not well-formed XML: {exc}"]
        problems += _schema_problems(root, schema_dir / "SystemStructureDescription.xsd", SSD_NAME)
        q = {k: v for k, v in NS.items()}
        for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", q):
            cname, src = comp.get("name"), comp.get("source")
            if src not in names:
                problems.append(f"component {cname}: source {src} is not in the archive")
                continue
            with tempfile.TemporaryDirectory() as td:
                fmu = Path(td) / Path(src).name
                fmu.write_bytes(z.read(src))
                try:
                    md = read_model_description(str(fmu), validate=False)
                except Exception as exc:  # noqa: BLE001
                    problems.append(f"component {cname}: cannot read {src}: {exc}")
                    continue
                if md.fmiVersion not in SSP_FMI_VERSIONS:
                    problems.append(f"component {cname}: {src} is an FMI {md.fmiVersion} FMU; "
                                    f"{SSP_FMI_NOTE}")
                    continue
                # missing or cut parts that would crash a tool loading it
                broken = fmu_archive(fmu, f"component {cname}:", shown=src)
                if broken:
                    problems += broken
                    continue
            mvars = {v.name: v for v in md.modelVariables}
            for con in comp.iterfind("ssd:Connectors/ssd:Connector", q):
                v = mvars.get(con.get("name"))
                if v is None:
                    problems.append(f"{cname}.{con.get('name')}: no such FMU variable")
                elif v.causality != con.get("kind"):
                    problems.append(f"{cname}.{v.name}: connector kind {con.get('kind')} but "
                                    f"causality {v.causality}")
                elif con.find("ssc:Real", q) is None or v.type != "Real":
                    problems.append(f"{cname}.{v.name}: connector type does not match {v.type}")
            for b in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", q):
                s = b.get("source")
                if s not in names:
                    problems.append(f"component {cname}: parameter set {s} is not in the archive")
                    continue
                try:
                    ssv = etree.fromstring(z.read(s))
                except etree.XMLSyntaxError as exc:
                    problems.append(f"{s} is not well-formed XML: {exc}")
                    continue
                problems += _schema_problems(ssv, schema_dir /
                                             "SystemStructureParameterValues.xsd", s)
                for p in ssv.iterfind("ssv:Parameters/ssv:Parameter", q):
                    v = mvars.get(p.get("name"))
                    if v is None or v.causality not in ("parameter", "input"):
                        problems.append(f"{s}: {p.get('name')} is not a parameter of {cname}")
    if not problems:
        try:
            fssd.read_ssd(str(path), validate=True)
        except Exception as exc:  # noqa: BLE001
            problems.append(f"fmpy.ssp.ssd.read_ssd: {exc}")
    return problems


def _schema_problems(root, xsd: Path, what: str) -> list[str]:
    from lxml import etree

    schema = etree.XMLSchema(file=str(xsd))
    if schema.validate(root):
        return []
    return [f"{what} line {e.line}: {e.message}" for e in schema.error_log]


def component_fmi_versions(path) -> dict[str, str]:
    """{component: fmiVersion} of an SSP archive's FMUs (read from their modelDescription.xml
    inside the archive, nothing loaded)."""
    from lxml import etree

    out = {}
    with zipfile.ZipFile(path) as z:
        root = etree.fromstring(z.read(SSD_NAME))
        for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
            src = comp.get("source")
            if src not in z.namelist():
                continue
            with zipfile.ZipFile(io.BytesIO(z.read(src))) as fmu:
                md = etree.fromstring(fmu.read("modelDescription.xml"))
            out[comp.get("name")] = md.get("fmiVersion")
    return out
