"""YAML run config -> JSON Schema -> typed, frozen :class:`Config`.

Every error is a one-line :class:`~fmc_pipeline.errors.ConfigError` that names the config file,
the dotted key (``outputs[0].path``, ``cloning.refine.max_rounds``) and, where it can, the YAML
line (``line 7: ...``); the line is also kept on the exception as ``.line``.

The YAML is read with YAML 1.2 core scalars instead of PyYAML's YAML 1.1 ones, because the 1.1
rules turn config values into surprises: ``1e-3`` is text there, ``010`` is 8, ``1:30`` is 90,
``no``/``on`` are booleans and ``2024-01-01`` is a date. Here numbers are decimal (``1e-3`` is a
float), booleans are only ``true``/``false`` and everything else is text. Duplicate keys, which
PyYAML silently resolves to the last one, are errors.

Defaults live only in the dataclasses below; ``schemas/config.v1.schema.json`` repeats them in
``"default"`` for the reader, and a test checks that the two agree.
"""

from __future__ import annotations

import difflib
import fnmatch
import functools
import glob
import json
import math
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

import jsonschema
import numpy as np
import yaml

from . import budgets
from .errors import ConfigError
from .io import trust

SCHEMA_RESOURCE = "config.v1.schema.json"
CONFIG_VERSION = 1


# --------------------------------------------------------------------------------------------
# Typed config
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FaceSpec:
    """One face of the run: a mesh file, its landmarks and (source only) which shapes to clone.

    mesh : names of the meshes/groups inside the file that form the face; None = all of it.
    blendshapes : shape name -> file, for formats that keep shapes in separate files (OBJ);
        None = the shapes stored in ``path``.
    include : names / fnmatch patterns of the shapes to clone; empty = every shape.
    exclude : names / fnmatch patterns to leave out, applied after ``include``.
    """

    path: Path
    mesh: list[str] | None
    landmarks: Path | None  # None: the feature points stored on the asset (USD)
    blendshapes: dict[str, Path] | None = None
    include: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    synthesize: bool = False  # source only: make the MPEG-4 shapes instead of reading shapes
    # How (source.synthesize: {from: ...}): "bumps" (synthesize: true), "rig" (solved from the
    # source's own shapes), "auto" (rig when the source has shapes, else bumps).
    synthesize_from: str = "bumps"
    fap_table: Path | None = None  # hand-edited FAP table (file) or "preset:NAME" for the rig
    landmark_checks: bool = True  # the geometric plausibility checks (landmarks/checks.py)
    landmarks_auto: bool = False  # landmarks: auto - detect them (landmarks/detect.py)
    auto_roles: bool = True  # meshes no part names get a role from their geometry


@dataclass(frozen=True)
class PartSpec:
    """A part of the asset that is not cloned as skin.

    role : ``rigid`` (eye, teeth: one rigid/affine motion per shape, of the source part; with
        no source part, each connected piece moves rigidly with the cloned motion around it),
        ``follow`` (lashes, brows, eye occlusion: bound to the cloned target skin and carried by
        it; target only), ``static`` (hair, glasses, body: exactly still; target only).
    """

    name: str
    source: list[str]
    target: list[str]
    motion: str = "rigid"
    role: str = "rigid"


@dataclass(frozen=True)
class NameOptions:
    """What the clones are called on the target (fmc_pipeline/names.py)."""

    preset: str = "none"
    map: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RefineOptions:
    """Iterative refinement of the RBF fit. ``min_spacing`` is a multiple of ENS0."""

    enabled: bool = False  # measured harmful by default: docs/decisions/001-...
    pairs_per_round: int = 125  # the paper's value
    max_rounds: int = 20
    min_spacing: float = 0.3  # x ENS0; with the ridge term this makes refinement pay (001)


@dataclass(frozen=True)
class ContourOptions:
    """Eye and lip contours. ``spacing`` is a multiple of ENS0."""

    walk: str = "geodesic"  # or "greedy", the paper's walk
    pairs: bool = False  # the paper's contour fit stage; measured harmful: docs/decisions/002
    spacing: float = 0.0


@dataclass(frozen=True)
class RegisterOptions:
    """Dense registration after the fit (cloning/register.py, docs/decisions/005)."""

    enabled: bool = True
    stiffness: tuple[float, ...] = (100.0, 30.0, 10.0, 3.0)
    iterations: int = 3
    landmark_weight: float = 1.0
    max_distance: float = 0.3  # x the target's ENS0
    contour_weight: float = 0.0  # lip and lid lines paired by arc length; 0 = off
    spacing: float = 0.2  # between the deformation graph's nodes, x the target's ENS0
    fine_spacing: float = 0.14  # a last pass on a finer graph; 0 = none
    fine_stiffness: tuple[float, ...] = (3.0, 1.0)


@dataclass(frozen=True)
class InteriorOptions:
    """Vertices with no honest source counterpart (cloning/interior.py); lengths x target ENS0."""

    enabled: bool = True
    max_distance: float = 0.25
    fade: float = 1.0
    width: float = 0.1


@dataclass(frozen=True)
class CloningOptions:
    """Algorithm settings; lengths are multiples of ENS0 (eye-nose separation of the source).

    moving_threshold : a vertex moves in a shape when |delta| > moving_threshold x ENS0.
    ray_length : refinement/projection ray length (the paper: ENS0 x 0.3125).
    projection_ray_length : projection ray length; None on construction = ``ray_length``.
    normal_offsets : a target vertex's distance along the source normal turns with the surface
        (beyond the paper; for targets finer than the source).
    """

    moving_threshold: float = 0.001
    ray_length: float = 0.3125
    refine: RefineOptions = field(default_factory=RefineOptions)
    projection_ray_length: float | None = None
    normal_offsets: bool = False
    contours: ContourOptions = field(default_factory=ContourOptions)
    smoothing: float = 2.0  # x ENS0; 0 = the paper's interpolation (docs/decisions/003, 004)
    # instead of smoothing when either face's feature points were detected (decision 017)
    detected_smoothing: float = 12.0
    # with detected points, a point the fit misses by over this x the median miss weighs less
    # (0 = all alike; set a priori, decision 017, twelfth round)
    detected_outlier_scale: float = 2.0
    # with detected points, where the target's lip contours start: "fit" (where G puts the
    # source's corners) or "points" (the detected corners); decision 017
    detected_mouth_corners: str = "fit"
    # the target's points detected, the source's typed: detect the source's too for the fit
    detect_both: bool = True
    slide_rounds: int = 20  # feature points slide over their one-ring; 0 = off (decision 004)
    projection_closest_ratio: float = 3.0  # 0 = every ray hit kept, as the paper (decision 004)
    register: RegisterOptions = field(default_factory=lambda: RegisterOptions())
    transport: str = "auto"  # auto | smooth | morph | registered | rotation (decision 006)
    auto_residual: float = 0.01  # transport auto: smooth below this RMS x target ENS0
    interior: InteriorOptions = field(default_factory=InteriorOptions)
    contact: bool = True  # openings the source closes close as far on the target (decision 008)

    def smoothing_for(self, detected: bool) -> tuple[str, float]:
        """(setting, value) of the fit's ridge term: ``detected_smoothing`` when either face's
        feature points were detected, else ``smoothing`` (decision 017)."""
        if detected:
            return "detected_smoothing", self.detected_smoothing
        return "smoothing", self.smoothing

    def detected_settings(self, detected: bool, target_detected: bool | None = None) -> dict:
        """The core settings (CloneSettings fields) that depend on whether either face's feature
        points were detected (``target_detected``: the target's, default ``detected``): one rule
        for ``run``, batch items and authoring.clone_prims. A typed target keeps its corners."""
        target = detected if target_detected is None else target_detected
        return {"smoothing": self.smoothing_for(detected)[1],
                "outlier_scale": self.detected_outlier_scale if detected else 0.0,
                "mouth_corners": self.detected_mouth_corners if target else "points"}

    def __post_init__(self):
        if self.projection_ray_length is None:
            object.__setattr__(self, "projection_ray_length", self.ray_length)


@dataclass(frozen=True)
class OutputSpec:
    """One file to write; the format follows the suffix of ``path``."""

    path: Path
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Config:
    """A validated run config; every path is absolute."""

    path: Path
    source: FaceSpec
    target: FaceSpec
    parts: tuple[PartSpec, ...]
    cloning: CloningOptions
    outputs: tuple[OutputSpec, ...]
    report: Path
    names: NameOptions = field(default_factory=NameOptions)
    asset_roots: tuple[Path, ...] = ()  # besides each asset's folder (io/trust.py)


# --------------------------------------------------------------------------------------------
# Public functions
# --------------------------------------------------------------------------------------------

def load_config(path: str | os.PathLike[str]) -> Config:
    """Read, validate and resolve the run config at ``path``; raises :class:`ConfigError`."""
    # The folder is resolved so that "../x" in the config means what the OS means by it even
    # when the folder is reached through a symlink; the file keeps its own name.
    given = Path(path).expanduser()
    config_path = given.absolute().parent.resolve() / given.name
    file = str(path)
    text = _read_text(config_path, file)
    doc = _Document.parse(text, file)
    _check_version(doc)
    _check_schema(doc)
    return _build(doc, config_path)


def selected_shape_names(names: list[str], spec: FaceSpec, *,
                         file: str | os.PathLike[str] | None = None) -> list[str]:
    """The shapes of ``names`` to clone under ``spec.include``/``spec.exclude``, in input order.

    Patterns are fnmatch patterns matched case-sensitively on every platform (shape names are not
    file names). An include pattern that matches none of ``names`` is a ConfigError naming
    ``source.include[i]``; ``file`` (the config path) goes into that message when given.
    """
    names = list(names)
    if spec.include:
        for index, pattern in enumerate(spec.include):
            if not any(fnmatch.fnmatchcase(name, pattern) for name in names):
                raise ConfigError(
                    f"{_show(pattern)} matches no blendshape of the source "
                    f"(it has {_list_preview(names)})",
                    file=None if file is None else str(file), field=f"source.include[{index}]")
        names = [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in spec.include)]
    return [n for n in names if not any(fnmatch.fnmatchcase(n, p) for p in spec.exclude)]


def config_from_data(data: Any, config_path: Path, file: str | None = None) -> Config:
    """A run config held as data (a batch item's effective config) through the same version,
    schema and build checks as :func:`load_config`; relative paths resolve beside
    ``config_path``, and errors name ``file`` (default: ``config_path``)."""
    doc = _Document(str(config_path) if file is None else file, data, {}, {})
    _check_version(doc)
    _check_schema(doc)
    return _build(doc, config_path)


def parse_yaml(text: str, file: str) -> Any:
    """YAML text under the config's rules and budgets (nesting, alias nodes, digits): for other
    small YAML files a user names, such as FAP tables."""
    return _Document.parse(text, file).data


def read_document(path: Path, file: str | None = None) -> _Document:
    """The YAML at ``path`` parsed with this module's rules and line numbers (for other file
    kinds that share the config's YAML dialect, such as batch files)."""
    file = str(path) if file is None else file
    return _Document.parse(_read_text(path, file), file)


@functools.cache
def config_schema() -> dict[str, Any]:
    """The config JSON Schema (draft 2020-12) shipped inside the package."""
    resource = resources.files("fmc_pipeline") / "schemas" / SCHEMA_RESOURCE
    return json.loads(resource.read_text(encoding="utf-8"))


# --------------------------------------------------------------------------------------------
# YAML with line numbers
# --------------------------------------------------------------------------------------------

_STR = "tag:yaml.org,2002:str"
_MERGE = "tag:yaml.org,2002:merge"


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 core-schema scalars (see the module docstring)."""


_DROPPED_TAGS = {"tag:yaml.org,2002:bool", "tag:yaml.org,2002:int", "tag:yaml.org,2002:float",
                 "tag:yaml.org,2002:timestamp", "tag:yaml.org,2002:value"}
_Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in _DROPPED_TAGS]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver("tag:yaml.org,2002:bool",
                              re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
# int before float: both are tried in registration order and every int also matches the float rule
_Loader.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"^[-+]?[0-9]+$"),
                              list("-+0123456789"))
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."))


def _construct_decimal_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    # PyYAML's int constructor reads a leading 0 as octal; YAML 1.2 decimal ints do not.
    text = loader.construct_scalar(node)
    digits = len(text.lstrip("+-"))
    if digits > budgets.current().digits:
        raise yaml.constructor.ConstructorError(
            None, None, f"an integer of {digits} digits exceeds the digits limit of "
                        f"{budgets.current().digits}", node.start_mark)
    return int(text, 10)


_QUOTED_OR_COMMENT = re.compile(r"""'[^']*'|"(?:\\.|[^"\\])*"|#[^\n]*""")


def _flow_depth_problem(text: str) -> str | None:
    """Before PyYAML sees the text: its scanner looks ahead over a whole flow collection, each
    step over every open level, so ``[[[[...`` 100k deep takes minutes before the composer
    could refuse it. Brackets outside quotes and comments are counted here instead."""
    bare = _QUOTED_OR_COMMENT.sub("", text)
    if "[" not in bare and "{" not in bare:
        return None
    steps = np.frombuffer(bare.encode("utf-8", "surrogatepass"), dtype=np.uint8)
    change = (np.isin(steps, (ord("["), ord("{"))).astype(np.int64)
              - np.isin(steps, (ord("]"), ord("}"))))
    if change.size and int(np.cumsum(change).max()) > budgets.current().nesting:
        return f"nested deeper than the nesting limit of {budgets.current().nesting}"
    return None


def _node_problem(node: yaml.Node) -> str | None:
    """Before anything walks the node graph: its size with every alias expanded (a 1 KB alias
    bomb expands to billions of nodes) and its depth, both under the budgets; iterative, and
    each shared node is sized once."""
    limits = budgets.current()
    sizes: dict[int, int] = {}
    stack: list[tuple[yaml.Node, int, bool]] = [(node, 1, False)]
    while stack:
        item, depth, children_done = stack.pop()
        if depth > limits.nesting:
            return f"nested deeper than the nesting limit of {limits.nesting}"
        children = ([v for pair in item.value for v in pair]
                    if isinstance(item, yaml.MappingNode) else
                    list(item.value) if isinstance(item, yaml.SequenceNode) else [])
        if children_done:
            sizes[id(item)] = 1 + sum(sizes.get(id(c), 1) for c in children)
            if sizes[id(item)] > limits.yaml_nodes:
                return (f"expands to more than the yaml_nodes limit of {limits.yaml_nodes} "
                        f"nodes (aliases repeat what they name)")
            continue
        if id(item) in sizes:
            continue
        stack.append((item, depth, True))
        stack.extend((c, depth + 1, False) for c in children if id(c) not in sizes)
    return None


_Loader.add_constructor("tag:yaml.org,2002:int", _construct_decimal_int)


_Key = str | int
_KeyPath = tuple[_Key, ...]


@dataclass
class _Document:
    """The parsed YAML plus the line of every key and value, keyed by key path."""

    file: str
    data: Any
    value_lines: dict[_KeyPath, int]
    key_lines: dict[_KeyPath, int]

    @classmethod
    def parse(cls, text: str, file: str) -> _Document:
        problem = _flow_depth_problem(text)
        if problem:
            _raise(problem, file=file)
        loader = _Loader(text)
        try:
            node = loader.get_single_node()
            problem = None if node is None else _node_problem(node)
            if problem:
                _raise(problem, file=file, line=node.start_mark.line + 1)
            if node is not None:
                _check_keys(node, file)
            data = None if node is None else loader.construct_document(node)
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            problem = exc.problem or exc.context or "unreadable YAML"
            if exc.context and exc.problem:
                problem = f"{problem} ({exc.context})"
            hint = ("indent with spaces; YAML does not allow tabs"
                    if "'\\t'" in problem else None)
            _raise(f"invalid YAML: {problem}", file=file,
                   line=None if mark is None else mark.line + 1, hint=hint)
        except yaml.reader.ReaderError as exc:
            line = text.count("\n", 0, exc.position) + 1 if exc.position is not None else None
            _raise(f"invalid YAML: character {exc.character!r} is not allowed in YAML", file=file,
                   line=line)
        except yaml.YAMLError as exc:
            _raise(f"invalid YAML: {exc}", file=file)
        except RecursionError:  # the composer recurses per level, before any check can run
            _raise(f"nested deeper than the nesting limit of {budgets.current().nesting}",
                   file=file)
        finally:
            loader.dispose()
        value_lines: dict[_KeyPath, int] = {}
        key_lines: dict[_KeyPath, int] = {}
        if node is not None:
            _record_lines(node, (), value_lines, key_lines, set())
        return cls(file, data, value_lines, key_lines)

    def line(self, path: _KeyPath) -> int | None:
        return self.value_lines.get(tuple(path))

    def key_line(self, path: _KeyPath) -> int | None:
        """Line of the key that names ``path`` (or of the list item); None for the root."""
        path = tuple(path)
        return self.key_lines.get(path, self.value_lines.get(path) if path else None)

    def error(self, message: str, path: _KeyPath, *, line: int | None = None,
              hint: str | None = None) -> NoReturn:
        _raise(message, file=self.file, field=_dotted(path),
               line=self.line(path) if line is None else line, hint=hint)


def _check_keys(node: yaml.Node, file: str, ancestors: frozenset[int] = frozenset()) -> None:
    """Before construction: every key is text and no mapping repeats a key."""
    if id(node) in ancestors:
        return
    ancestors = ancestors | {id(node)}
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE:
                pass
            elif not isinstance(key_node, yaml.ScalarNode) or key_node.tag != _STR:
                shown = key_node.value if isinstance(key_node, yaml.ScalarNode) else "a collection"
                _raise(f"key {_show(shown)} must be text; quote it", file=file,
                       line=key_node.start_mark.line + 1)
            elif key_node.value in seen:
                _raise(f"duplicate key {_show(key_node.value)} (first on line "
                       f"{seen[key_node.value]})", file=file, line=key_node.start_mark.line + 1)
            else:
                seen[key_node.value] = key_node.start_mark.line + 1
            _check_keys(value_node, file, ancestors)
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            _check_keys(item, file, ancestors)


def _record_lines(node: yaml.Node, path: _KeyPath, value_lines: dict, key_lines: dict,
                  ancestors: set[int]) -> None:
    # Runs after construction, when merge keys (<<) have been flattened into node.value; a later
    # key overrides an earlier one exactly as in the constructed data.
    if id(node) in ancestors:  # a recursive alias
        return
    value_lines[path] = node.start_mark.line + 1
    ancestors.add(id(node))
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                child = (*path, key_node.value)
                key_lines[child] = key_node.start_mark.line + 1
                _record_lines(value_node, child, value_lines, key_lines, ancestors)
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            key_lines[(*path, index)] = item.start_mark.line + 1
            _record_lines(item, (*path, index), value_lines, key_lines, ancestors)
    ancestors.discard(id(node))


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

def _read_text(config_path: Path, file: str) -> str:
    try:
        trust.check_input(config_path, error=ConfigError)
        budgets.check("config_kb", round(config_path.stat().st_size / 1024, 1), file=file,
                      field=None, error=ConfigError, unit=" KB")
        return config_path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        _raise("config file not found", file=file)
    except IsADirectoryError:
        _raise("is a folder, not a config file", file=file)
    except UnicodeDecodeError as exc:
        _raise(f"not UTF-8 text (byte {exc.start})", file=file)
    except OSError as exc:
        _raise(f"cannot read the config: {exc.strerror or exc}", file=file)


def _check_version(doc: _Document) -> None:
    data = doc.data
    if data is None:
        _raise("the config is empty; expected a mapping with version, source, target, outputs",
               file=doc.file)
    if not isinstance(data, dict):
        _raise(f"the config must be a mapping of keys (version, source, ...), got "
               f"{_describe(data)}", file=doc.file, line=doc.line(()))
    version = data.get("version")
    # A newer config is refused before the schema, whose complaints would only confuse.
    if isinstance(version, int | float) and not isinstance(version, bool) \
            and version != CONFIG_VERSION:
        doc.error(f"unsupported config version {version}; this fmc-pipeline reads version "
                  f"{CONFIG_VERSION}", ("version",))


@functools.cache
def _validator() -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(config_schema())


def _check_schema(doc: _Document, validator: jsonschema.protocols.Validator | None = None
                  ) -> None:
    problems = []
    for error in (validator or _validator()).iter_errors(doc.data):
        problems.extend(_explain(error, doc))
    if not problems:
        return
    # Report the first problem in document order, the way a user reads and fixes the file.
    problems.sort(key=lambda p: (p[2] if p[2] is not None else 0, _dotted(p[0])))
    path, message, line = problems[0]
    more = len(problems) - 1
    if more:
        message += f" (and {more} more problem{'s' if more > 1 else ''})"
    _raise(message, file=doc.file, field=_dotted(path), line=line)


_Problem = tuple[_KeyPath, str, int | None]  # key path, message, line


def _explain(error: jsonschema.ValidationError, doc: _Document) -> list[_Problem]:
    """(key path, message, line) for one schema error: our words, not jsonschema's."""
    path: _KeyPath = tuple(error.absolute_path)
    kind, expected, instance, schema = (error.validator, error.validator_value, error.instance,
                                        error.schema)
    if kind == "additionalProperties":
        allowed = list(schema.get("properties", {}))
        out = []
        for key in instance:
            if key in allowed:
                continue
            words = [f"unknown key {_show(key)}"]
            close = difflib.get_close_matches(str(key), allowed, n=1)
            if close:
                words.append(f"did you mean {_show(close[0])}?")
            words.append(f"allowed: {', '.join(allowed)}")
            out.append(((*path, key), "; ".join(words), doc.key_line((*path, key))))
        return out
    if kind == "required":
        missing = [key for key in expected if key not in instance]
        return [((*path, key), f"missing required key {_show(key)}", doc.key_line(path))
                for key in missing[:1]]
    line = doc.line(path)
    if kind == "type":
        types = [expected] if isinstance(expected, str) else list(expected)
        wanted = " or ".join(_TYPE_WORDS.get(t, t) for t in types)
        message = f"expected {wanted}, got {_describe(instance)}"
    elif kind == "const":
        message = f"must be {json.dumps(expected)}, got {_describe(instance)}"
    elif kind == "enum":
        message = (f"must be one of {', '.join(map(str, expected))}; got {_describe(instance)}")
    elif kind in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum"):
        sign = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=",
                "exclusiveMaximum": "<"}[kind]
        message = f"must be {sign} {expected}, got {instance!r}"
    elif kind in ("minItems", "minProperties"):
        message = "must not be empty"
    elif "propertyNames" in error.schema_path:
        message = "names must not be empty text"
    elif kind == "minLength":
        message = "must not be empty text"
    else:  # a keyword this module has no words for yet: jsonschema's message, on one line
        message = error.message
    return [(path, message, line)]


_TYPE_WORDS = {"object": "a mapping", "array": "a list", "string": "text", "number": "a number",
               "integer": "an integer", "boolean": "true or false", "null": "null"}


# --------------------------------------------------------------------------------------------
# Building the typed config
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Input:
    """A file the run reads, kept with the key that named it (for 'would overwrite' errors)."""

    path: Path
    key: _KeyPath


class _Builder:
    def __init__(self, doc: _Document, config_path: Path):
        self.doc = doc
        self.base = config_path.parent
        self.inputs: list[_Input] = [_Input(config_path, ())]

    def resolve(self, value: str, key: _KeyPath) -> Path:
        if "\0" in value:
            self.doc.error("a path cannot hold a NUL character", key)
        try:
            os.fsencode(value)
        except UnicodeError:  # "\udae3" in YAML: a lone surrogate no file system can name
            self.doc.error(f"{_show(value)} is not valid Unicode (a lone surrogate)", key)
        try:
            path = Path(value).expanduser()
        except RuntimeError as exc:  # ~unknownuser
            self.doc.error(f"cannot expand {_show(value)}: {exc}", key)
        return path if path.is_absolute() else self.base / path

    def input_file(self, value: str, key: _KeyPath) -> Path:
        path = self.resolve(value, key)
        if not path.exists():
            self.doc.error(f"file not found: {path}", key)
        if not path.is_file():
            self.doc.error(f"not a file: {path}", key)
        self.inputs.append(_Input(path, key))
        return path

    def face(self, data: dict, key: str) -> FaceSpec:
        mesh = data.get("mesh")
        return FaceSpec(
            path=self.input_file(data["path"], (key, "path")),
            mesh=None if mesh is None else _as_list(mesh),
            landmarks=self.input_file(data["landmarks"], (key, "landmarks"))
            if data.get("landmarks", "auto") != "auto" else None,
            blendshapes=self.blendshapes(data["blendshapes"], (key, "blendshapes"))
            if "blendshapes" in data else None,
            include=tuple(_as_list(data.get("include", FaceSpec.include))),
            exclude=tuple(_as_list(data.get("exclude", FaceSpec.exclude))),
            synthesize=self.synthesize(data, key),
            **self.synthesize_how(data.get("synthesize"), key),
            landmark_checks=bool(data.get("landmark_checks", True)),
            landmarks_auto=data.get("landmarks") == "auto",
            auto_roles=bool(data.get("auto_roles", True)),
        )

    def synthesize_how(self, value, key: str) -> dict:
        """``synthesize: {from: rig|bumps|auto, fap_table: FILE|preset:NAME}`` (the schema
        checks the types); ``synthesize: true`` is ``{from: bumps}``."""
        if not isinstance(value, dict):
            return {}
        how = {"synthesize_from": value.get("from", "auto")}
        table = value.get("fap_table")
        if table is not None:
            how["fap_table"] = Path(table) if str(table).startswith("preset:") \
                else self.input_file(table, (key, "synthesize", "fap_table"))
        return how

    def synthesize(self, data: dict, key: str) -> bool:
        if data.get("synthesize", False) in (False, None):
            return False
        if "blendshapes" in data:
            self.doc.error("synthesize makes the shapes: leave out blendshapes",
                           (key, "synthesize"))
        return True

    def blendshapes(self, value: dict | list | str, key: _KeyPath) -> dict[str, Path]:
        if isinstance(value, dict):
            return {name: self.input_file(item, (*key, name)) for name, item in value.items()}
        if isinstance(value, list):
            shapes: dict[str, Path] = {}
            for index, item in enumerate(value):
                path = self.input_file(item, (*key, index))
                self._add_shape(shapes, path, (*key, index))
            return shapes
        return self.blendshape_glob(value, key)

    def blendshape_glob(self, pattern: str, key: _KeyPath) -> dict[str, Path]:
        expanded = self.resolve(pattern, key)
        relative = not Path(pattern).expanduser().is_absolute()
        # root_dir keeps glob characters in the config's own folder name ("shots[v2]") literal
        found = glob.glob(pattern if relative else str(expanded),
                          root_dir=self.base if relative else None, recursive=True)
        paths = sorted((self.base / p if relative else Path(p)) for p in found)
        paths = [p for p in paths if p.is_file()]
        if not paths:
            where = f" in {self.base}" if relative else ""
            self.doc.error(f"no file matches {_show(pattern)}{where}", key)
        shapes: dict[str, Path] = {}
        for path in sorted(paths, key=lambda p: (p.stem, str(p))):
            self._add_shape(shapes, path, key)
            self.inputs.append(_Input(path, key))
        return shapes

    def _add_shape(self, shapes: dict[str, Path], path: Path, key: _KeyPath) -> None:
        if path.stem in shapes:
            self.doc.error(f"two blendshape files are both named {_show(path.stem)}: "
                           f"{shapes[path.stem]} and {path}", key)
        shapes[path.stem] = path

    def parts(self, items: list[dict]) -> tuple[PartSpec, ...]:
        parts: list[PartSpec] = []
        first_index: dict[str, int] = {}
        owner = {"source": {}, "target": {}}  # group name -> index of the part that has it
        for index, item in enumerate(items):
            name = item["name"]
            if name in first_index:
                other = first_index[name]
                self.doc.error(f"duplicate part name {_show(name)} (also parts[{other}], line "
                               f"{self.doc.line(('parts', other, 'name'))})",
                               ("parts", index, "name"))
            first_index[name] = index
            for side in ("source", "target"):
                for group in _as_list(item.get(side, [])):
                    if group in owner[side]:
                        self.doc.error(f"group {_show(group)} is already in part "
                                       f"{_show(items[owner[side][group]]['name'])}",
                                       ("parts", index, side))
                    owner[side][group] = index
            role = item.get("role", PartSpec.role)
            if role == "rigid" and "source" not in item and "target" not in item:
                self.doc.error("a rigid part needs `source` (the source part whose motion it "
                               "takes), `target` (moved piece by piece by the cloned motion "
                               "around it) or both", ("parts", index))
            if role != "rigid" and "source" in item:
                self.doc.error(f"a {role} part takes no motion from the source; give only "
                               "`target`", ("parts", index, "source"))
            if role != "rigid" and "target" not in item:
                self.doc.error(f"a {role} part needs `target`", ("parts", index))
            parts.append(PartSpec(name=name, source=_as_list(item.get("source", [])),
                                  target=_as_list(item.get("target", [])),
                                  motion=item.get("motion", PartSpec.motion), role=role))
        return tuple(parts)

    def names(self, data: dict) -> NameOptions:
        return NameOptions(**{k: v for k, v in data.items() if k in ("preset", "map")})

    def cloning(self, data: dict) -> CloningOptions:
        self._check_finite(data, ("cloning",))
        refine = data.get("refine", {})
        projection = data.get("projection", {})
        contours = data.get("contours", {})
        # Only keys present are passed, so the dataclass defaults stay the one source of truth.
        return CloningOptions(
            **{k: float(data[k]) for k in ("moving_threshold", "ray_length", "smoothing",
                                           "detected_smoothing", "detected_outlier_scale")
               if k in data},
            refine=RefineOptions(**{k: _REFINE_TYPES[k](v) for k, v in refine.items()}),
            projection_ray_length=float(projection["ray_length"])
            if "ray_length" in projection else None,
            **({"projection_closest_ratio": float(projection["closest_ratio"])}
               if "closest_ratio" in projection else {}),
            **{k: int(data[k]) for k in ("slide_rounds",) if k in data},
            **{k: bool(data[k]) for k in ("normal_offsets", "contact", "detect_both")
               if k in data},
            contours=ContourOptions(**{k: _CONTOUR_TYPES[k](v) for k, v in contours.items()}),
            **({"transport": str(data["transport"])} if "transport" in data else {}),
            **({"detected_mouth_corners": str(data["detected_mouth_corners"])}
               if "detected_mouth_corners" in data else {}),
            **({"auto_residual": float(data["auto_residual"])} if "auto_residual" in data
               else {}),
            register=RegisterOptions(**_register_options(data.get("register", {}))),
            interior=InteriorOptions(**{k: bool(v) if k == "enabled" else float(v)
                                        for k, v in data.get("interior", {}).items()}),
        )

    def _check_finite(self, value: Any, key: _KeyPath) -> None:
        if isinstance(value, dict):
            for name, item in value.items():
                self._check_finite(item, (*key, name))
        elif isinstance(value, float) and not math.isfinite(value):
            self.doc.error(f"must be a finite number, got {value!r}", key)

    def outputs(self, items: list[dict]) -> tuple[OutputSpec, ...]:
        outputs: list[OutputSpec] = []
        for index, item in enumerate(items):
            key = ("outputs", index, "path")
            path = self.resolve(item["path"], key)
            if not path.suffix:
                self.doc.error(f"{path.name!r} has no suffix; the suffix chooses the format "
                               "(e.g. .glb)", key)
            if path.is_dir():
                self.doc.error(f"is a folder: {path}", key)
            self._check_not_input(path, key)
            for other_index, other in enumerate(outputs):
                if _same_file(path, other.path):
                    self.doc.error(f"same file as outputs[{other_index}].path ({path})", key)
            outputs.append(OutputSpec(path=path, options=dict(item.get("options", {}))))
        return tuple(outputs)

    def report(self, value: str | None, outputs: tuple[OutputSpec, ...]) -> Path:
        key = ("report",)
        if value is None:
            first = outputs[0].path
            path = first.with_name(f"{first.stem}.report.json")
        else:
            path = self.resolve(value, key)
        self._check_not_input(path, key)
        for index, output in enumerate(outputs):
            if _same_file(path, output.path):
                self.doc.error(f"report {path} is the same file as outputs[{index}].path", key)
        return path

    def _check_not_input(self, path: Path, key: _KeyPath) -> None:
        for item in self.inputs:
            if _same_file(path, item.path):
                what = _dotted(item.key) if item.key else "the config file itself"
                self.doc.error(f"would overwrite an input ({what}: {item.path})", key,
                               hint="write outputs to a folder of their own, e.g. out/")


def _build(doc: _Document, config_path: Path) -> Config:
    data = doc.data
    builder = _Builder(doc, config_path)
    source = builder.face(data["source"], "source")
    target = builder.face(data["target"], "target")
    parts = builder.parts(data.get("parts", []))
    cloning = builder.cloning(data.get("cloning", {}))
    outputs = builder.outputs(data["outputs"])
    report = builder.report(data.get("report"), outputs)
    roots = tuple(builder.resolve(r, ("asset_roots", i))
                  for i, r in enumerate(data.get("asset_roots", [])))
    return Config(path=config_path, source=source, target=target, parts=parts, cloning=cloning,
                  outputs=outputs, report=report, names=builder.names(data.get("names", {})),
                  asset_roots=roots)


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------

def _raise(message: str, *, file: str, field: str | None = None, line: int | None = None,
           hint: str | None = None) -> NoReturn:
    if line is not None:
        message = f"line {line}: {message}"
    error = ConfigError(_one_line(message), file=file, field=field, hint=hint)
    error.line = line
    raise error


def _one_line(text: str) -> str:
    return " ".join(text.split())


_PLAIN_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def _dotted(path: _KeyPath) -> str | None:
    """('outputs', 0, 'path') -> 'outputs[0].path'; odd keys quoted: blendshapes['mouth.L']."""
    if not path:
        return None
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        elif isinstance(part, str) and _PLAIN_KEY.match(part):
            text += f".{part}" if text else part
        else:
            text += f"[{part!r}]"
    return text


def _show(value: Any) -> str:
    """A value for a message: repr escapes line breaks and invisible characters."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str):
        return f"text {_show(value)}"
    if isinstance(value, int):
        return f"the integer {value}"
    if isinstance(value, float):
        return f"the number {value!r}"
    return _show(value)


def _list_preview(names: list[str], limit: int = 8) -> str:
    if not names:
        return "no blendshapes"
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")


def _as_list(value: str | list[str] | tuple[str, ...]) -> list[str]:
    return [value] if isinstance(value, str) else list(value)


# The schema's "integer" also admits 125.0 and its "number" admits 1; the dataclasses hold
# exactly the annotated types.
_CONTOUR_TYPES = {"walk": str, "pairs": bool, "spacing": float}
_REFINE_TYPES = {"enabled": bool, "pairs_per_round": int, "max_rounds": int, "min_spacing": float}


def _same_file(a: Path, b: Path) -> bool:
    """Whether a and b are one file: after resolving symlinks, or one inode (hard links,
    case-insensitive file systems)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _register_options(data: dict) -> dict:
    """cloning.register's keys (schema-checked) as RegisterOptions fields."""
    types = {"enabled": bool, "iterations": int, "landmark_weight": float, "max_distance": float,
             "contour_weight": float, "spacing": float, "fine_spacing": float}
    out = {k: types[k](v) for k, v in data.items() if k in types}
    for key in ("stiffness", "fine_stiffness"):
        if key in data:
            out[key] = tuple(float(v) for v in data[key])
    return out
