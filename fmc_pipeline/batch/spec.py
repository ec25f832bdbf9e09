"""Batch file (schemas/batch.v1.schema.json) -> items, each one self-contained run config.

A batch file is the shared part of a run config (source, parts, cloning, outputs, report) plus a
``targets:`` list of files and globs. Every item's *effective config* is plain data with absolute
paths, checked by the same loader a run config goes through (:func:`config.config_from_data`),
so a batch item and ``fmc-pipeline run`` on the config ``batch plan`` writes for it are one job.

Problems with the batch file as a whole (schema, a glob matching nothing, two items of one name,
outputs without ``{name}``) raise :class:`ConfigError` (exit 2) before anything runs; a problem
of one item's config (a landmarks file that is not there) fails that item only.
"""

from __future__ import annotations

import copy
import functools
import glob
import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
from referencing import Registry, Resource

from ..config import Config, config_from_data, config_schema, read_document
from ..config import _check_schema as check_schema
from ..errors import ConfigError, FmcError

SCHEMA_RESOURCE = "batch.v1.schema.json"
BATCH_VERSION = 1
NAME = "{name}"


@dataclass(frozen=True)
class Item:
    """One target of a batch.

    data : the effective run config (absolute paths), what ``batch plan`` writes.
    config : ``data`` loaded, or None when it failed to load (``error`` says why).
    """

    index: int  # of its entry in ``targets``
    name: str
    data: dict[str, Any]
    config: Config | None
    error: ConfigError | None = None


@dataclass(frozen=True)
class Batch:
    path: Path
    items: tuple[Item, ...]
    manifest: Path
    executor: dict[str, Any]


@functools.cache
def batch_schema() -> dict[str, Any]:
    resource = resources.files("fmc_pipeline") / "schemas" / SCHEMA_RESOURCE
    return json.loads(resource.read_text(encoding="utf-8"))


@functools.cache
def _validator() -> jsonschema.Draft202012Validator:
    # The batch schema points into the config schema for the parts they share.
    config = config_schema()
    registry = Registry().with_resource(config["$id"], Resource.from_contents(config))
    return jsonschema.Draft202012Validator(batch_schema(), registry=registry)


def is_batch_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` reads as a batch file (a mapping with ``targets``); False for anything
    else, whose own loader then says what is wrong with it."""
    try:
        data = read_document(_absolute_file(path), str(path)).data
    except FmcError:
        return False
    return isinstance(data, dict) and "targets" in data


def load_batch(path: str | os.PathLike[str]) -> Batch:
    """Read and check the batch file; every item's config is loaded (errors kept per item)."""
    batch_path = _absolute_file(path)
    file = str(path)
    doc = read_document(batch_path, file)
    data = doc.data
    if not isinstance(data, dict):
        raise ConfigError("a batch file is a mapping with version, source, targets, outputs",
                          file=file)
    version = data.get("version")
    if isinstance(version, int) and not isinstance(version, bool) and version != BATCH_VERSION:
        raise ConfigError(f"unsupported batch version {version}; this fmc-pipeline reads "
                          f"version {BATCH_VERSION}", file=file, field="version")
    check_schema(doc, _validator())
    base = batch_path.parent
    targets = _expand_targets(data["targets"], base, file)
    templated = [o["path"] for o in data["outputs"]] + ([data["report"]] if "report" in data
                                                         else [])
    if len(targets) > 1:
        for k, value in enumerate(templated):
            if NAME not in value:
                field = f"outputs[{k}].path" if k < len(data["outputs"]) else "report"
                raise ConfigError(f"{value!r} has no {NAME}: every target would write it",
                                  file=file, field=field,
                                  hint="e.g. out/{name}/{name}.glb")
    items = tuple(_item(k, name, entry, data, base, batch_path, file)
                  for name, entry, k in targets)
    _check_detected_files(items, file)
    manifest = _manifest_path(data, base, batch_path.stem)
    return Batch(batch_path, items, manifest, dict(data.get("executor", {})))


def _check_detected_files(items: tuple[Item, ...], file: str) -> None:
    """Two targets with ``landmarks: auto`` whose detected points would land in one file
    (their reports share a folder and their meshes a file name): the second would replace the
    first's, which the first's report names."""
    from ..outputs import detected_landmarks_path

    seen: dict[Path, str] = {}
    for item in items:
        if item.config is None or not item.config.target.landmarks_auto:
            continue
        path = detected_landmarks_path(item.config, item.config.target, "target")
        if path in seen:
            raise ConfigError(f"targets {seen[path]!r} and {item.name!r} would both write their "
                              f"detected points to {path}", file=file,
                              field=f"targets[{item.index}].landmarks",
                              hint="give each target its own report folder, e.g. "
                                   "report: out/{name}/{name}.report.json")
        seen[path] = item.name


# ---------------------------------------------------------------------------------- targets

def _expand_targets(entries: list[dict], base: Path,
                    file: str) -> list[tuple[str, dict, int]]:
    """(name, target entry with ``path``, index in ``targets``) per item, in file order; names
    unique."""
    found: list[tuple[str, dict, str, int]] = []
    for k, entry in enumerate(entries):
        where = f"targets[{k}]"
        if "path" in entry:
            path = _resolve(entry["path"], base)
            name = entry.get("name", path.stem)
            found.append((name, {**entry, "path": str(path)}, where, k))
            continue
        pattern = entry["glob"]
        given = Path(pattern).expanduser()
        relative = not given.is_absolute()
        # root_dir keeps glob characters in the batch file's own folder name literal
        matches = glob.glob(pattern if relative else str(given),
                            root_dir=base if relative else None, recursive=True)
        paths = sorted(p for p in ((base / m if relative else Path(m)) for m in matches)
                       if p.is_file())
        if not paths:
            raise ConfigError(f"no file matches {pattern!r} in {base}", file=file,
                              field=f"{where}.glob")
        rest = {k2: v for k2, v in entry.items() if k2 != "glob"}
        for path in paths:
            item = {**rest, "path": str(path)}
            if "landmarks" in item:
                item["landmarks"] = item["landmarks"].replace(NAME, path.stem)
            found.append((path.stem, item, f"{where}.glob", k))
    seen: dict[str, str] = {}
    for name, _, where, _ in found:
        if name in seen:
            raise ConfigError(f"two targets are both named {name!r} (also {seen[name]}); give "
                              f"one a name", file=file, field=where)
        seen[name] = where
        if not name or name.startswith(".") or "/" in name or "\\" in name:
            raise ConfigError(f"{name!r} cannot name an item's files", file=file, field=where)
    return [(name, entry, k) for name, entry, _, k in found]


def _item(entry_index: int, name: str, entry: dict, data: dict, base: Path, batch_path: Path,
          file: str) -> Item:
    """The effective config of one target, loaded; a config error is kept as the item's."""
    effective = effective_config(name, entry, data, base)
    try:
        config = config_from_data(effective, batch_path, file)
    except ConfigError as error:
        return Item(entry_index, name, effective, None, _item_error(error, entry_index, file))
    return Item(entry_index, name, effective, config)


def _item_error(error: ConfigError, index: int, file: str) -> ConfigError:
    """The loader's error, its key moved to where the batch file says it (target.landmarks ->
    targets[3].landmarks)."""
    field = error.field or ""
    if field.startswith("target."):
        field = f"targets[{index}]." + field[len("target."):]
    elif field.startswith("parts"):
        field = f"targets[{index}].{field}"
    return ConfigError(error.bare_message, file=file, field=field or None, hint=error.hint)


def effective_config(name: str, entry: dict, data: dict, base: Path) -> dict[str, Any]:
    """The run config one target gets: absolute paths, ``{name}`` filled in."""
    target = {"path": entry["path"]}
    for key in ("mesh", "landmarks"):
        if key in entry:
            target[key] = entry[key]
    if "landmarks" in target and target["landmarks"] != "auto":
        target["landmarks"] = str(_resolve(target["landmarks"], base))
    config: dict[str, Any] = {"version": 1, "source": _absolute_source(data["source"], base),
                              "target": target}
    parts = entry.get("parts", data.get("parts"))
    if parts:
        config["parts"] = copy.deepcopy(parts)
    for key in ("cloning", "names"):
        if key in data:
            config[key] = copy.deepcopy(data[key])
    if "asset_roots" in data:
        config["asset_roots"] = [str(_resolve(root, base)) for root in data["asset_roots"]]
    config["outputs"] = [{**copy.deepcopy(o), "path": str(_resolve(_fill(o["path"], name), base))}
                         for o in data["outputs"]]
    if "report" in data:
        config["report"] = str(_resolve(_fill(data["report"], name), base))
    return config


def _absolute_source(source: dict, base: Path) -> dict:
    source = copy.deepcopy(source)
    for key in ("path", "landmarks"):
        if key in source and source[key] != "auto":
            source[key] = str(_resolve(source[key], base))
    shapes = source.get("blendshapes")
    if isinstance(shapes, str):  # a glob: the folder part made absolute, its pattern kept
        if not Path(shapes).expanduser().is_absolute():
            source["blendshapes"] = os.path.join(glob.escape(str(base)), shapes)
    elif isinstance(shapes, list):
        source["blendshapes"] = [str(_resolve(p, base)) for p in shapes]
    elif isinstance(shapes, dict):
        source["blendshapes"] = {n: str(_resolve(p, base)) for n, p in shapes.items()}
    return source


def _manifest_path(data: dict, base: Path, stem: str) -> Path:
    if "manifest" in data:
        return _resolve(data["manifest"], base)
    first = data["outputs"][0]["path"]
    folder = Path(first.split(NAME, 1)[0] + "x").parent  # the folder before the first {name}
    return _resolve(str(folder / f"{stem}.manifest.jsonl"), base)


def _fill(template: str, name: str) -> str:
    return template.replace(NAME, name)


def _resolve(value: str, base: Path) -> Path:
    path = Path(value).expanduser()
    path = path if path.is_absolute() else base / path
    return Path(os.path.normpath(path))


def _absolute_file(path: str | os.PathLike[str]) -> Path:
    given = Path(path).expanduser()
    return given.absolute().parent.resolve() / given.name
