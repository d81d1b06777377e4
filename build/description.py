"""The modelDescription.xml writers (step 4 of build_fmus.py): the tool's XML rewritten
from the interface table, FMI 2.0 (:func:`rewrite_model_description`) and FMI 3.0
(:func:`rewrite_model_description3`); ``FmiTarget.model_description`` says which."""
from __future__ import annotations

from types import ModuleType
from xml.etree import ElementTree as ET

from .common import DEFAULT_EXPERIMENT, BuildError
from .table import format_start, parse_unit, same_start, time_derivative_unit


def _dependency_unknown(parent: ET.Element, index: int, dependencies: list[int]) -> None:
    attrib = {"index": str(index), "dependencies": " ".join(map(str, dependencies))}
    if dependencies:
        attrib["dependenciesKind"] = " ".join(["dependent"] * len(dependencies))
    ET.SubElement(parent, "Unknown", attrib)


def _variable_facts(var: dict, vr: str, slave_start: str | None, where: str) -> tuple[dict, dict]:
    """The attributes the build writes for a table variable (FMI 2.0 and 3.0): its own
    (name, value reference, description, causality, variability, initial) and its value's
    (start from the table, which must equal the slave's; unit). Parameters are
    ``initial="exact"``, outputs ``initial="calculated"``."""
    attrib = {"name": var["name"], "valueReference": vr, "description": var["description"],
              "causality": var["causality"], "variability": var["variability"]}
    value = {}
    if var["causality"] == "parameter":
        attrib["initial"] = "exact"
    elif var["causality"] == "output":
        attrib["initial"] = "calculated"
    if var["causality"] != "output":
        if not same_start(slave_start, var):
            raise BuildError(f"{where}: the slave starts at {slave_start}, "
                             f"the table at {var['start']!r}")
        value["start"] = format_start(var)
    if var["type"] == "Real":
        value["unit"] = var["unit"]
    return attrib, value


def _units_categories_experiment(root: ET.Element, source: ET.Element, units: list[str]) -> None:
    """Append UnitDefinitions (SI base-unit exponents of ``units``, each once; none if empty),
    the tool's LogCategories and DefaultExperiment: the elements between the interface
    elements and ModelVariables, in schema order (FMI 2.0 and 3.0 alike)."""
    definitions = ET.SubElement(root, "UnitDefinitions")
    for name in dict.fromkeys(units):
        unit = ET.SubElement(definitions, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {b: str(e) for b, e in parse_unit(name).items()})
    if not len(definitions):
        root.remove(definitions)
    if source.find("LogCategories") is not None:
        root.append(source.find("LogCategories"))
    ET.SubElement(root, "DefaultExperiment",
                  {key: repr(value) for key, value in DEFAULT_EXPERIMENT.items()})


def _slave_model_description(xml: bytes, interface: ModuleType, variables: str):
    """pythonfmu's (or pythonfmu3's) modelDescription and its registered variables (the
    elements at path ``variables``), after checking that the model is ``MODEL_NAME`` and
    that the table's variables come first, with the same names in the same order."""
    source = ET.fromstring(xml)
    model = interface.MODEL_NAME
    if source.get("modelName") != model:
        raise BuildError(f"the slave's modelName is {source.get('modelName')!r}, "
                         f"but MODEL_NAME is {model!r}")
    registered = source.findall(variables)
    names = [sv.get("name") for sv in registered]
    expected = [var["name"] for var in interface.VARIABLES]
    if names[:len(expected)] != expected:
        raise BuildError(f"{model}: the slave registers the variables {names}, but "
                         f"interface.VARIABLES lists {expected} first (same names, same order)")
    return source, registered


def rewrite_model_description(xml: bytes, interface: ModuleType, guid: str) -> bytes:
    """Return modelDescription.xml regenerated from pythonfmu's and the table."""
    source, registered = _slave_model_description(xml, interface, "ModelVariables/ScalarVariable")
    table = interface.VARIABLES
    model = interface.MODEL_NAME
    if len(registered) != len(table):
        raise BuildError(f"{model}: the slave registers the variables "
                         f"{[sv.get('name') for sv in registered]}, but interface.VARIABLES "
                         f"lists {[var['name'] for var in table]} (same names, same order)")

    root = ET.Element("fmiModelDescription",
                      dict(source.attrib, description=interface.MODEL_DESCRIPTION, guid=guid))
    root.append(source.find("CoSimulation"))

    _units_categories_experiment(root, source, [var["unit"] for var in table
                                                if var["type"] == "Real"])

    variables = ET.SubElement(root, "ModelVariables")
    for sv, var in zip(registered, table):
        where = f"{model}: variable {var['name']!r}"
        slave_value = sv[0] if len(sv) else None
        if slave_value is None or slave_value.tag != var["type"]:
            raise BuildError(f"{where} is registered as "
                             f"{getattr(slave_value, 'tag', None)}, not {var['type']}")
        if sv.get("causality") != var["causality"]:
            raise BuildError(f"{where} is registered with causality "
                             f"{sv.get('causality')!r}, not {var['causality']!r}")
        attrib, value = _variable_facts(var, sv.get("valueReference"), slave_value.get("start"),
                                        where)
        ET.SubElement(ET.SubElement(variables, "ScalarVariable", attrib), var["type"], value)

    index = {var["name"]: i for i, var in enumerate(table, start=1)}
    parameters = [index[v["name"]] for v in table if v["causality"] == "parameter"]
    outputs = [var for var in table if var["causality"] == "output"]
    structure = ET.SubElement(root, "ModelStructure")
    if outputs:
        direct = {var["name"]: sorted(index[n] for n in var["depends_on"]) for var in outputs}
        outputs_element = ET.SubElement(structure, "Outputs")
        initial_element = ET.SubElement(structure, "InitialUnknowns")
        for var in outputs:
            name = var["name"]
            _dependency_unknown(outputs_element, index[name], direct[name])
            _dependency_unknown(initial_element, index[name],
                                sorted(set(direct[name]) | set(parameters)))

    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}




def rewrite_model_description3(xml: bytes, interface: ModuleType, guid: str, *,
                                capabilities: dict[str, dict[str, bool]]) -> bytes:
    """Return the FMI 3.0 modelDescription.xml regenerated from pythonfmu3's and the table.

    The table variables (value references 0..n-1) get their description, variability,
    ``initial``, unit and start written from the table (the start as ``repr``: the same
    double as the FMI 2.0 build, where pythonfmu3 writes ``%.16g``); after them come the
    slave's own variables: ``time`` (unit s), the local continuous states of
    ``interface.STATE_LOCALS`` and the derivatives (unit: :func:`time_derivative_unit` of
    their state's). ModelStructure as in FMI 2.0 (dependencies from ``depends_on``; with
    continuous states an output also depends on them), the capability flags
    ``capabilities`` (``{"ModelExchange": {flag: value}, "CoSimulation": ...}``: an
    interface element the tool wrote gets its modelIdentifier and these flags),
    instantiationToken = ``guid``.
    """
    source, registered = _slave_model_description(xml, interface, "ModelVariables/*")
    table = interface.VARIABLES
    model = interface.MODEL_NAME
    locals_ = {v["name"]: v for v in getattr(interface, "STATE_LOCALS", ())}
    extra = registered[len(table):]
    if not extra or extra[0].get("name") != "time" or extra[0].get("causality") != "independent":
        raise BuildError(f"{model}: the FMI 3.0 slave must register 'time' (independent) "
                         f"right after the table variables")

    root = ET.Element("fmiModelDescription", dict(source.attrib, description=interface.MODEL_DESCRIPTION,
                                                  instantiationToken=guid))
    for kind, flags in capabilities.items():
        element = source.find(kind)
        if element is not None:
            ET.SubElement(root, kind, {"modelIdentifier": element.get("modelIdentifier"),
                                       **{f: str(v).lower() for f, v in flags.items()}})

    unit_of = {var["name"]: var["unit"] for var in table if var["type"] == "Real"}
    unit_of["time"] = "s"
    unit_of.update({name: v["unit"] for name, v in locals_.items()})
    by_vr = {sv.get("valueReference"): sv.get("name") for sv in registered}
    derivative_of = {}
    for sv in extra[1:]:
        name = sv.get("name")
        if sv.get("derivative") is not None:
            state = by_vr.get(sv.get("derivative"))
            if state not in unit_of:
                raise BuildError(f"{model}: {name} is the derivative of an unknown state")
            derivative_of[name] = state
            unit_of[name] = time_derivative_unit(unit_of[state])
        elif name not in locals_:
            raise BuildError(f"{model}: the FMI 3.0 slave registers {name!r}, which is neither "
                             f"in the table nor in STATE_LOCALS nor a derivative")

    _units_categories_experiment(root, source, list(unit_of.values()))

    variables = ET.SubElement(root, "ModelVariables")
    for sv, var in zip(registered, table):
        where = f"{model}: variable {var['name']!r}"
        if sv.tag != _FMI3_TYPES[var["type"]]:
            raise BuildError(f"{where} is registered as {sv.tag}, not {_FMI3_TYPES[var['type']]}")
        if sv.get("causality") != var["causality"]:
            raise BuildError(f"{where} is registered with causality "
                             f"{sv.get('causality')!r}, not {var['causality']!r}")
        attrib, value = _variable_facts(var, sv.get("valueReference"), sv.get("start"), where)
        ET.SubElement(variables, sv.tag, {**attrib, **value})   # FMI 3.0: one element
    for sv in extra:
        attrib = dict(sv.attrib)
        name = attrib["name"]
        attrib["unit"] = unit_of[name]
        if name in locals_:
            attrib["description"] = locals_[name]["description"]
        ET.SubElement(variables, sv.tag, attrib)

    vr = {sv.get("name"): sv.get("valueReference") for sv in registered}
    states = [vr[s] for s in derivative_of.values()]
    parameters = [vr[v["name"]] for v in table if v["causality"] == "parameter"]
    structure = ET.SubElement(root, "ModelStructure")

    def unknown(tag, name, dependencies):
        attrib = {"valueReference": vr[name]}
        if dependencies is not None:
            attrib["dependencies"] = " ".join(dependencies)
            if dependencies:
                attrib["dependenciesKind"] = " ".join(["dependent"] * len(dependencies))
        ET.SubElement(structure, tag, attrib)

    outputs = [var for var in table if var["causality"] == "output"]
    direct = {var["name"]: sorted((vr[n] for n in var["depends_on"]), key=int) for var in outputs}
    for var in outputs:
        unknown("Output", var["name"],
                sorted(direct[var["name"]] + [s for s in states if s != vr[var["name"]]], key=int))
    for name in derivative_of:
        unknown("ContinuousStateDerivative", name, None)
    for var in outputs:
        unknown("InitialUnknown", var["name"], sorted(set(direct[var["name"]]) | set(parameters), key=int))
    for name in [*locals_, *derivative_of]:
        unknown("InitialUnknown", name, None)

    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
