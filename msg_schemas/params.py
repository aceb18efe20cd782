"""ROS 2 parameter files and `-p` overrides as rcl reads them, checked against what a node declares.

rcl hands a node every value of a file's sections whose node name matches it and every `-p`, and
a name the node never declares is silently ignored: a misspelt `t_rbc` or `t_minn_c` would leave
the default in force unseen. `undeclared` names each such value, with the nearest declared name
(difflib), so the node can refuse it (msg_schemas.rosnode.run does). Pure: no rclpy.

File format (rcl's): top-level keys are node names, `/**` (every node), `/**/NAME` (NAME in any
namespace), `/ns/NAME` or a plain `NAME` (the root namespace's); each holds one key,
`ros__parameters`, a mapping of values (nested mappings are dotted names).
"""

from __future__ import annotations

import difflib
import re
from pathlib import Path

import yaml

WILDCARD = "/**"


class ParamsFileError(ValueError):
    """A parameter file that is not what rcl reads, or a value no node takes; the message names
    the file, the node and the parameter."""


def _flatten(prefix: str, values: dict, origin: str, out: dict) -> None:
    """Nested mappings are dotted names, as rcl reads them (`a: {b: 1}` is `a.b`)."""
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            _flatten(name + ".", value, origin, out)
        elif value is None:
            raise ParamsFileError(f"{origin}: {name}: no value")
        else:
            out[name] = value


def sections(path) -> dict[str, dict]:
    """Node name pattern, as the file writes it -> its parameters; ParamsFileError (one line
    naming the file) for a file that is missing, not YAML, or not a parameter file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ParamsFileError(f"{path}: cannot read the parameter file: {err.strerror}") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ParamsFileError(f"{path}: not valid YAML{where}: "
                              f"{getattr(err, 'problem', None) or ' '.join(str(err).split())}") from None
    if not isinstance(data, dict):
        raise ParamsFileError(f"{path}: expected node names at the top level, got {type(data).__name__}")
    out = {}
    for node, section in data.items():
        if not isinstance(section, dict) or set(section) != {"ros__parameters"} or \
                not isinstance(section["ros__parameters"], dict):
            raise ParamsFileError(f"{path}: {node}: expected a mapping with the one key ros__parameters")
        params: dict = {}
        _flatten("", section["ros__parameters"], f"{path}: {node}", params)
        out[str(node)] = params
    return out


def matches(pattern: str, fqn: str) -> bool:
    """Whether a file's node name `pattern` applies to the node `fqn` (/ns/name), as rcl reads
    it: a name without a leading slash is in the root namespace, `*` is one name part, `**` any
    number of parts."""
    parts = ("/" + pattern.lstrip("/")).split("/")[1:]
    regex = "".join("(/[^/]+)*" if p == "**" else "/[^/]+" if p == "*" else "/" + re.escape(p)
                    for p in parts)
    return re.fullmatch(regex, fqn) is not None


def nearest(name: str, names) -> str:
    """ ' (did you mean X?)' for the closest of `names`, or where to find them."""
    close = difflib.get_close_matches(name, sorted(names), n=1)
    return f" (did you mean {close[0]}?)" if close else " (--help lists the node's parameters)"


def ros_arguments(args: list[str]) -> tuple[list[str], list[str]]:
    """(parameter files, `-p` names) of a command line's `--ros-args ... [--]` parts."""
    files, names, ros, k = [], [], False, 0
    while k < len(args):
        a = args[k]
        if a == "--ros-args":
            ros = True
        elif a == "--":
            ros = False
        elif ros and a == "--params-file" and k + 1 < len(args):
            files.append(args[k + 1])
            k += 1
        elif ros and a in ("-p", "--param") and k + 1 < len(args):
            names.append(args[k + 1].split(":=", 1)[0])
            k += 1
        k += 1
    return files, names


def undeclared(fqn: str, declared, args: list[str]) -> list[str]:
    """What of a command line's parameter files and `-p` the node `fqn` does not declare, one
    line each (file, section, node, parameter, nearest name).

    A `-p` and a section naming the node must name its parameters. `/**` (or another pattern
    ending in a wildcard) applies to every node: in a file whose every section applies to this node it is this node's
    alone and checked likewise; in a file for several nodes a value this node lacks is presumed
    another's (the launcher checks such a file against all of its nodes)."""
    declared = set(declared)
    files, names = ros_arguments(args)
    out = []
    for rule in names:   # NAME, or NODE:NAME for one node of the process
        node, _, name = rule.rpartition(":")
        if (not node or matches(node, fqn)) and name not in declared:
            out.append(f"-p {rule}: not a parameter of node {fqn}{nearest(name, declared)}")
    for path in files:
        found = sections(path)
        alone = all(matches(key, fqn) for key in found)
        for key, values in found.items():
            generic = key.rstrip("/").rsplit("/", 1)[-1] in ("*", "**")   # /**, /**/*, /ns/*
            if not matches(key, fqn) or (generic and not alone):
                continue
            out += [f"{path}: {key}: {name} is not a parameter of node {fqn}{nearest(name, declared)}"
                    for name in values if name not in declared]
    return out
