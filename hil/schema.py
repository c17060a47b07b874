"""JSON Schemas of a scenario file and of report.json, and the scenario's Markdown tables.

Generated, never written by hand: the scenario's schema comes from the loader's own key
specifications (hil.scenario.SECTIONS and MOTOR_KEYS, each Key's Check and doc,
hil.scenario.reference_specs with hil.reference.REFERENCE_SCHEMA, each shipped firmware's
defaults, motor and tick range, hil.faults.KINDS, WHEN and CHOICES), so a key, its type,
default, range, choices and meaning are stated once. The tables of
docs/scenario-schema.md are rendered from the schema (`scenario_markdown`), and
hil/schemas/*.schema.json are the shipped copies (`hil schema scenario|report`;
tests/test_schema.py checks that the copies and the page are current).

What a JSON Schema cannot say, the loader alone checks and the descriptions name: rules
between keys (motor.l1 < motor.l0, motor.l_q < motor.l_d, load.step_times increasing and as
long as load.step_values, bus.data_bitrate >= bus.bitrate), a duration that is a whole
number of ticks, a tick that divides 1 ms, and TOML's nan and inf (JSON has no such
numbers: a validator that reads TOML as JSON refuses them there).

report.json's schema: the fields a reader can count on (`REPORT_FIELDS`), each with its
unit from hil.report.unit_of.
"""
from __future__ import annotations

import copy
import json
import re
from importlib import resources
from typing import Any

DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_FILES = {"scenario": "scenario.schema.json", "report": "report.schema.json"}

_JSON_TYPES = {
    "number": {"type": "number"},
    "int": {"type": "integer"},
    "str": {"type": "string"},
    "bool": {"type": "boolean"},
    "numbers": {"type": "array", "items": {"type": "number"}},
    "table": {"type": "object"},
}


def _plain(value: Any) -> Any:
    """A default as JSON data (numpy scalars and tuples made plain)."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    return value


def _merge(into: dict, extra) -> dict:
    """`extra`'s keywords into `into` (an `items` schema merged, not replaced)."""
    for word, value in (extra or {}).items():
        if word == "items" and isinstance(into.get("items"), dict):
            into["items"] = {**into["items"], **value}
        else:
            into[word] = copy.deepcopy(value)
    return into


def key_schema(key, extra=None) -> dict:
    """One hil.scenario.Key as a JSON Schema: its type, its Check's keywords (on the items
    of an array of numbers), `extra` keywords, its default and doc."""
    out = copy.deepcopy(_JSON_TYPES[key.type])
    if key.check is not None:
        if key.type == "numbers":
            _merge(out, {"items": dict(key.check.schema)})
        else:
            _merge(out, key.check.schema)
    _merge(out, extra)
    from hil.scenario import REQUIRED

    if key.default is not REQUIRED and key.default is not None:
        out["default"] = _plain(key.default)
    if key.doc:
        out["description"] = key.doc
    return out


def section_schema(specs: dict, extra: dict | None = None, closed: bool = True) -> dict:
    """A table of keys: each key's schema, the ones without a default required; `closed`:
    no other key."""
    extra = extra or {}
    out = {"type": "object",
           "properties": {name: key_schema(spec, extra.get(name)) for name, spec in specs.items()}}
    from hil.scenario import REQUIRED

    required = [name for name, spec in specs.items() if spec.default is REQUIRED]
    if required:
        out["required"] = required
    if closed:
        out["additionalProperties"] = False
    return out


def _when(path: list[str], value: Any) -> dict:
    """`if` clause: the key at `path` (tables from the root) is present and equals `value`."""
    schema: dict = {"const": value}
    for name in reversed(path):
        schema = {"properties": {name: schema}, "required": [name]}
    return schema


def _kinded(common: dict, kinds: dict, extra: dict | None = None) -> dict:
    """A section whose keys follow its `kind`: the common keys, and for each kind its whole
    table (common keys and its own, closed)."""
    out = section_schema(common, extra, closed=False)
    out["allOf"] = [{"if": _when(["kind"], kind), "then": section_schema(specs, extra)}
                    for kind, specs in kinds.items()]
    return out


def _firmwares() -> dict:
    """Each shipped firmware by name (hil.drives)."""
    from hil import drives

    return {name: drives.firmware_for(name) for name in drives.firmware_names()}


def _firmware_section(firmwares: dict) -> tuple[dict, list]:
    """[firmware]'s schema, and the root's rules of each firmware (its motor, its ticks)."""
    from hil.scenario import SECTIONS, firmware_key

    name_key = SECTIONS["firmware"]["name"]
    out = section_schema(SECTIONS["firmware"], closed=False)
    out["properties"]["name"]["anyOf"] = [
        {"enum": sorted(firmwares)},
        {"pattern": r"^[A-Za-z_][A-Za-z0-9_.]*:[A-Za-z_][A-Za-z0-9_]*$",
         "description": "a user's firmware.program.Firmware as module:ATTRIBUTE"}]
    out["allOf"] = []
    root_rules = []
    for name, firmware in sorted(firmwares.items()):
        props = {"name": key_schema(name_key)}
        for key, default in (getattr(firmware, "defaults", None) or {}).items():
            spec = firmware_key(default)  # None: a value of another type, taken as given
            props[key] = key_schema(spec) if spec is not None else {"description": "taken as given"}
        then = {"type": "object", "properties": props, "additionalProperties": False}
        out["allOf"].append({"if": _when(["name"], name), "then": then})
        rule: dict = {}
        motor = getattr(firmware, "motor_kind", "")
        if motor:
            rule["motor"] = {"properties": {"kind": {"const": motor}}}
        tick_range = getattr(firmware, "tick_range", None)
        if tick_range:
            rule["scenario"] = {"properties": {"tick": {"minimum": tick_range[0],
                                                        "maximum": tick_range[1]}}}
        if rule:
            root_rules.append({"if": _when(["firmware", "name"], name),
                               "then": {"properties": rule}})
    return out, root_rules


def fault_schema() -> dict:
    """One fault table (`[[faults.inject]]`, `hil run --fault`), from hil.faults.KINDS."""
    from hil import faults

    json_type = {str: "string", int: "integer", float: "number"}
    common = {"kind": {"type": "string", "enum": list(faults.KINDS)}}
    for key, (typ, lowest) in faults.WHEN.items():
        common[key] = {"type": json_type[typ], "minimum": lowest}
    common["at"]["description"] = "[s] trigger: the fault starts at this time"
    common["tick"]["description"] = "trigger: the fault starts at this tick"
    common["speed_above"]["description"] = ("[rad/s] trigger: the fault starts when |speed| "
                                            "first exceeds it (plant-side faults)")
    common["count"]["description"] = "lasting: frames (bus faults) or ticks"
    common["duration"]["description"] = "[s] lasting (neither count nor duration: for ever)"
    kinds = []
    for kind, params in faults.KINDS.items():
        props = dict(common)
        props["kind"] = {"const": kind}
        required = ["kind"]
        for key, (typ, default) in params.items():
            p: dict = {"type": json_type[typ]}
            if key in faults.CHOICES:
                p["enum"] = list(faults.CHOICES[key])
            if default is faults.REQUIRED:
                required.append(key)
            else:
                p["default"] = default
            props[key] = p
        kinds.append({"if": _when(["kind"], kind),
                      "then": {"properties": props, "required": required,
                               "additionalProperties": False}})
    exclusive = [list(pair) for group in (faults.TRIGGERS, faults.LASTING)
                 for i, a in enumerate(group) for pair in [(a, b) for b in group[i + 1:]]]
    return {"type": "object", "required": ["kind"], "properties": common, "allOf": kinds,
            "not": {"anyOf": [{"required": pair} for pair in exclusive]},
            "description": "one trigger of at, tick, speed_above; count or duration, not both"}


def scenario_schema() -> dict:
    """The scenario file's JSON Schema (draft 2020-12)."""
    from hil.reference import REFERENCE_KEYS, REFERENCE_SCHEMA
    from hil.scenario import (CONVERTER_FOR_MOTOR, MOTOR_KEYS, REQUIRED_SECTIONS,
                              SECTION_ORDER, SECTIONS, reference_specs)

    firmwares = _firmwares()
    properties = {}
    for name in SECTION_ORDER:
        if name == "motor":
            properties[name] = _kinded(SECTIONS["motor"], {k: {**SECTIONS["motor"], **keys}
                                                          for k, keys in MOTOR_KEYS.items()})
        elif name == "reference":
            properties[name] = _kinded(SECTIONS["reference"],
                                       {k: reference_specs(k) for k in REFERENCE_KEYS},
                                       REFERENCE_SCHEMA)
        elif name == "firmware":
            properties[name], firmware_rules = _firmware_section(firmwares)
        elif name == "faults":
            properties[name] = {
                "type": "object", "additionalProperties": False,
                "description": "fault injection (docs/faults.md)",
                "properties": {
                    "seed": {"type": "integer", "minimum": 0,
                             "description": "the faults' seed (default: scenario.seed)"},
                    "inject": {"type": "array", "items": {"$ref": "#/$defs/fault"}},
                    "extra": {"type": "array", "items": {"$ref": "#/$defs/fault"},
                              "description": "what hil run --fault adds"},
                }}
        else:
            properties[name] = section_schema(SECTIONS[name])
    motor_rules = [{"if": _when(["motor", "kind"], motor),
                    "then": {"properties": {"converter": {"properties": {
                        "kind": {"const": converter}}}}}}
                   for motor, converter in CONVERTER_FOR_MOTOR.items()]
    return {
        "$schema": DRAFT,
        "title": "hil scenario",
        "description": ("A hil scenario file (TOML). Generated from hil.scenario's key "
                        "specifications; the loader also checks the rules between keys "
                        "that the descriptions name (docs/scenario-schema.md)."),
        "type": "object",
        "properties": properties,
        "required": list(REQUIRED_SECTIONS),
        "additionalProperties": False,
        "allOf": motor_rules + firmware_rules,
        "$defs": {"fault": fault_schema()},
    }


# --- report.json ------------------------------------------------------------------------

# the fields of report.json a reader can count on: dotted path (list items as []) -> JSON
# type(s); every one is present (a number that was NaN is null). Each one's unit is
# hil.report.unit_of(path).
_NUMBER = ["number", "null"]
REPORT_FIELDS = {
    "schema": "integer",
    "settings": "object",
    "run": "object",
    "run.transport": "string",
    "run.ticks": "integer",
    "run.ticks_planned": "integer",
    "run.tick": "number",
    "run.simulated_time": "number",
    "run.wall_time": "number",
    "run.realtime_factor": _NUMBER,
    "run.outcome": "string",
    "run.error": ["string", "null"],
    "faults": "array",
    "faults[]": "object",
    "metrics": "object",
    "isr_timing": "object",
    "isr_timing.isrs": "array",
    "isr_timing.isrs[]": "object",
    "isr_timing.isrs[].name": "string",
    "isr_timing.isrs[].period_ns": "number",
    "isr_timing.isrs[].budget_ns": "number",
    "isr_timing.isrs[].calls": "integer",
    "isr_timing.isrs[].mean_ns": _NUMBER,
    "isr_timing.isrs[].max_ns": _NUMBER,
    "isr_timing.isrs[].overruns": "integer",
    "isr_timing.isrs[].over_budget": "integer",
    "isr_timing.isrs[].interrupted": ["integer", "null"],
    "isr_timing.isrs[].reruns": ["object", "null"],
    "isr_timing.isrs[].cold_calls": "integer",
    "isr_timing.isrs[].cold_ns": "array",
    "isr_timing.isrs[].cold_ns[]": "number",
    "isr_timing.isrs[].cold_max_ns": _NUMBER,
    "isr_timing.isrs[].load": _NUMBER,
    "isr_timing.measurement_overhead": "object",
    "isr_timing.assumption": "string",
    "bus": "object",
    "bus.frames": "object",
    "bus.load": "object",
    "bus.load.bitrate": "number",
    "bus.load.data_bitrate": "number",
    "bus.load.load_percent": _NUMBER,
    "bus.load.per_frame_percent": "object",
    "bus.load.over_100_percent": "boolean",
    "bus.load.application_frames_load_percent": _NUMBER,
    "counters": "object",
    "units": "array",
}


def report_schema() -> dict:
    """report.json's JSON Schema: REPORT_FIELDS required, each described by its unit; other
    fields allowed (a run adds its facts)."""
    from hil.report import SCHEMA_VERSION, UNITS, unit_of

    root: dict = {"type": "object"}
    for path, json_type in REPORT_FIELDS.items():
        node = root
        parts = path.split(".")
        for part in parts[:-1]:
            name = part[:-2] if part.endswith("[]") else part
            node = node["properties"][name]
            if part.endswith("[]"):
                node = node["items"]
        last = parts[-1]
        name = last[:-2] if last.endswith("[]") else last
        if last.endswith("[]"):  # the items of an array already declared
            node["properties"][name]["items"] = {"type": json_type}
            continue
        field: dict = {"type": json_type}
        unit = unit_of(path)
        if unit and json_type not in ("object", "array", "string", "boolean"):
            field["description"] = f"[{unit}]"
        node.setdefault("properties", {})[name] = field
        node.setdefault("required", []).append(name)
    props = root["properties"]
    props["schema"]["const"] = SCHEMA_VERSION
    props["run"]["properties"]["outcome"]["enum"] = ["completed", "failed"]
    props["units"]["items"] = {"type": "array", "prefixItems": [{"type": "string"}] * 2,
                               "minItems": 2, "maxItems": 2}
    props["units"]["description"] = ("[dotted-path pattern, unit] pairs, the first match "
                                     "wins: " + "; ".join(f"{p}: {u}" for p, u in UNITS))
    props["bus"]["properties"]["load"]["description"] = (
        "the load the traffic would put on a real bus at the scenario's bitrates, in percent "
        "of the bus's time (over 100 %: it would not fit)")
    return {"$schema": DRAFT, "title": "hil report.json", **root}


def schema(name: str) -> dict:
    """The schema called `name` ("scenario" or "report")."""
    return {"scenario": scenario_schema, "report": report_schema}[name]()


def schema_text(name: str) -> str:
    """The schema as the shipped file holds it."""
    return json.dumps(schema(name), indent=2) + "\n"


def shipped_schema_text(name: str) -> str:
    """The shipped copy (hil/schemas/)."""
    return resources.files("hil").joinpath("schemas", SCHEMA_FILES[name]).read_text()


# --- the scenario's Markdown tables ---------------------------------------------------------

def _code(value: Any) -> str:
    return "`" + json.dumps(value) + "`"


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:.12g}"


def _powers_of_two(values) -> bool:
    return (len(values) > 2 and all(isinstance(v, int) and not isinstance(v, bool)
                                    for v in values)
            and values == [2**k for k in range(len(values))])


def _rule(schema: dict) -> str:
    """A key's constraint keywords in words."""
    parts = []
    if "enum" in schema:
        values = schema["enum"]
        if _powers_of_two(values):
            parts.append(f"a power of two, 1 to {values[-1]}")
        else:
            parts.append(" \\| ".join(_code(v) for v in values))
    if "const" in schema:
        parts.append(_code(schema["const"]))
    if "anyOf" in schema:
        parts.append(" or ".join(_rule(sub) or sub.get("description", "") for sub in schema["anyOf"]))
    if "pattern" in schema and schema["pattern"] != r"\S" and "description" in schema:
        parts.append(schema["description"])
    low, high = schema.get("minimum"), schema.get("maximum")
    if "exclusiveMinimum" in schema:
        parts.append(f"> {_num(schema['exclusiveMinimum'])}")
    if low is not None and high is not None:
        parts.append(f"{_num(low)} to {_num(high)}")
    elif low is not None:
        parts.append(f">= {_num(low)}")
    elif high is not None:
        parts.append(f"<= {_num(high)}")
    if schema.get("multipleOf") == 2:
        parts.append("even")
    if schema.get("pattern") == r"\S":
        parts.append("not empty")
    if schema.get("minItems") == 1:
        parts.append("not empty")
    items = schema.get("items")
    if isinstance(items, dict):
        inner = _rule(items)
        if inner:
            parts.append(f"each {inner}")
    return ", ".join(parts)


_TOML_TYPES = {"object": "table", "number": "number", "integer": "integer",
               "string": "string", "boolean": "boolean", "array": "array", "null": "none"}


def _type(schema: dict) -> str:
    """A key's type in TOML's words."""
    t = schema.get("type", "")
    if t == "array":
        items = schema.get("items", {})
        inner = items.get("type") or ("table" if "$ref" in items else "value")
        return f"array of {_TOML_TYPES.get(inner, inner)}s"
    if isinstance(t, list):
        return " or ".join(_TOML_TYPES[x] for x in t)
    return _TOML_TYPES.get(t, t)


def _table(properties: dict, required=(), skip=()) -> list[str]:
    lines = ["| key | type | default | rule | meaning |", "|---|---|---|---|---|"]
    for key, s in properties.items():
        if key in skip:
            continue
        if key in required:
            default = "required"
        elif "default" in s:
            default = _code(s["default"])
        else:  # none, or one that follows another key (the meaning says which)
            default = "(see meaning)" if "default" in s.get("description", "") else ""
        meaning = s.get("description", "").replace("|", "\\|")
        lines.append(f"| `{key}` | {_type(s)} | {default} | {_rule(s)} | {meaning} |")
    return lines


def scenario_markdown(schema: dict | None = None) -> str:
    """The tables of docs/scenario-schema.md, rendered from the scenario schema."""
    schema = schema or scenario_schema()
    out = []
    required_sections = schema["required"]
    for section, s in schema["properties"].items():
        need = "required" if section in required_sections else "optional"
        out += [f"### [{section}] ({need})", ""]
        if section == "faults":
            out += _table(s["properties"]) + [""]
            fault = schema["$defs"]["fault"]
            out += [f"Each fault table ({fault['description']}): `kind` and its keys, and "
                    f"these keys of when it acts:", ""]
            out += _table(fault["properties"], skip=("kind",)) + [""]
            out += ["| kind | keys (required in bold) |", "|---|---|"]
            for rule in fault["allOf"]:
                then = rule["then"]
                keys = []
                for key, p in then["properties"].items():
                    if key == "kind" or key in fault["properties"]:
                        continue
                    text = f"`{key}` {_type(p)}"
                    if _rule(p):
                        text += f" ({_rule(p)})"
                    if "default" in p:
                        text += f" = {_code(p['default'])}"
                    keys.append(f"**{text}**" if key in then["required"] else text)
                kind = rule["if"]["properties"]["kind"]["const"]
                out.append(f"| `{kind}` | {', '.join(keys) or 'none'} |")
            out.append("")
            continue
        out += _table(s["properties"], s.get("required", ())) + [""]
        for rule in s.get("allOf", ()):
            value = rule["if"]["properties"]
            (key, cond), = value.items()
            then = rule["then"]
            own = {k: v for k, v in then["properties"].items() if k not in s["properties"]
                   or (section == "firmware" and k != "name")}
            out += [f"#### [{section}] {key} = {_code(cond['const'])}", ""]
            if own:
                out += _table(own, then.get("required", ())) + [""]
            else:
                out += ["No keys of its own.", ""]
    rules = []
    for rule in schema["allOf"]:
        (top, cond), = rule["if"]["properties"].items()
        (key, value), = cond["properties"].items()
        for target, t in rule["then"]["properties"].items():
            for k, v in t["properties"].items():
                rules.append(f"- {top}.{key} = {_code(value['const'])}: {target}.{k} "
                             f"{_rule(v)}")
    out += ["### Rules between sections", "", *rules, ""]
    return "\n".join(out)


MARK_BEGIN = ("<!-- generated by `hil schema scenario --markdown`: edit hil/scenario.py, "
              "not this -->")
MARK_END = "<!-- end of the generated tables -->"


def generated_block(page: str) -> str | None:
    """The generated part of docs/scenario-schema.md (between the marks), or None."""
    match = re.search(re.escape(MARK_BEGIN) + r"\n(.*)" + re.escape(MARK_END), page, re.DOTALL)
    return match.group(1) if match else None
