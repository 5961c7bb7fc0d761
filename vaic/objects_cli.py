"""`vaic objects`: build, list and show the object library.

vaic objects build MESH_OR_KIND... [--out out/objects/] [--mass-kg M | --density D]
vaic objects list [--out out/objects/]
vaic objects show NAME... [--out out/objects/] [--json]
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Annotated, Literal

import tyro

from hoidata.errors import ConfigError, VaicError


@dataclasses.dataclass(frozen=True)
class ObjectsCommand:
    """Object library: turn meshes (OBJ/STL/PLY) and procedural objects (box, cart,
    skateboard) into simulation-ready assets, OUT/<name>/ with <name>.xml (MJCF: one
    free body, explicit inertia, visual and convex collision geoms), template.npy (the
    point-cloud template) and object.json; list them; show one. `build` exits 1 if any
    input failed (the others are still built)."""

    action: Annotated[Literal["build", "list", "show"], tyro.conf.Positional]
    """build: make assets from INPUTS; list: the assets in --out; show: assets by name."""
    inputs: Annotated[
        tuple[str, ...],
        tyro.conf.Positional,
        tyro.conf.arg(metavar="INPUT...", help_behavior_hint="(build, show: required)"),
    ] = ()
    """build: mesh files or procedural kinds (box, cart, skateboard); show: object names
    in --out or asset folders; list: library folders (default --out)."""
    out: Path = Path("out/objects")
    """Library folder: each asset is written to OUT/<name>/."""
    name: str | None = None
    """Asset name (one input only); default: the mesh file's stem, or <kind>_<seed>."""
    mass_kg: float | None = None
    """Mass in kg; overrides --density. Procedural: the box's mass, the cart's body
    mass, the skateboard's deck mass."""
    density: float = 1000.0
    """Density in kg/m^3 for meshes without --mass-kg."""
    template_points: int = 256
    """Points in the point-cloud template."""
    seed: int = 0
    """Seed of the template sampling, CoACD and the procedural parameters."""
    coacd_threshold: float = 0.2
    """CoACD concavity threshold in [0.01, 1]: lower gives more, finer collision parts
    and takes longer (0.1 takes several seconds on the OMOMO box)."""
    max_parts: int = 16
    """Most convex collision parts per mesh."""
    param: Annotated[
        tuple[str, ...], tyro.conf.arg(metavar="KEY=VALUE", help_behavior_hint="(default: none)")
    ] = ()
    """Procedural parameters set explicitly, KEY=VALUE (e.g. wheel_radius_m=0.06)."""
    nominal: bool = False
    """Procedural: start from the nominal parameters instead of sampling them."""
    json: bool = False
    """list/show: print JSON instead of tables."""


def _parse_params(items: tuple[str, ...]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--param expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {key.strip()}: expected a number, got {value!r}") from None
    return out


def _check_options(cmd: ObjectsCommand) -> dict[str, float]:
    if cmd.template_points < 1:
        raise ConfigError(f"--template-points must be >= 1, got {cmd.template_points}")
    if cmd.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {cmd.seed}")
    if cmd.mass_kg is not None and not cmd.mass_kg > 0:
        raise ConfigError(f"--mass-kg must be > 0, got {cmd.mass_kg}")
    if not cmd.density > 0:
        raise ConfigError(f"--density must be > 0 (kg/m^3), got {cmd.density}")
    if not 0.01 <= cmd.coacd_threshold <= 1.0:
        raise ConfigError(f"--coacd-threshold must lie in [0.01, 1], got {cmd.coacd_threshold}")
    if cmd.max_parts < 1:
        raise ConfigError(f"--max-parts must be >= 1, got {cmd.max_parts}")
    if cmd.name is not None and len(cmd.inputs) > 1:
        raise ConfigError("--name needs exactly one input")
    return _parse_params(cmd.param)


def _fail(err, item: str, message: str) -> None:
    """One red line per failed input; the message names the input when it does not."""
    from rich.text import Text

    text = message if message.startswith(str(item)) else f"{item}: {message}"
    err.print(Text.assemble(("failed", "red"), " ", text), soft_wrap=True)


def _fmt_mass(value: float) -> str:
    return f"{value:.3f}"


def _summary(asset) -> dict:
    return {
        "name": asset.name,
        "kind": asset.kind,
        "mass_kg": asset.mass_kg,
        "collision_parts": asset.num_collision_parts,
        "template_points": asset.template_points,
        "folder": str(asset.folder),
    }


def _build(cmd: ObjectsCommand, console, err) -> int:
    from rich.table import Table
    from rich.text import Text

    from hoidata.objects.library import build_object, default_name, is_procedural

    params = _check_options(cmd)
    if not cmd.inputs:
        raise ConfigError("build needs at least one mesh file or kind (box, cart, skateboard)")
    if params and not all(is_procedural(i) for i in cmd.inputs):
        raise ConfigError("--param applies to procedural objects only (box, cart, skateboard)")
    table = Table(title=f"objects -> {cmd.out}/")
    for column in ("name", "kind", "mass kg", "collision parts", "template", "notes"):
        table.add_column(column)
    failed: list[tuple[str, str]] = []
    claimed: dict[str, str] = {}
    for source in cmd.inputs:
        asset_name = cmd.name if cmd.name is not None else default_name(source, cmd.seed)
        if asset_name in claimed:  # it would silently replace the asset just built
            failed.append(
                (
                    source,
                    f"its asset name '{asset_name}' is also {claimed[asset_name]}'s, which it "
                    "would replace; build it on its own with --name",
                )
            )
            continue
        claimed[asset_name] = source
        try:
            asset = build_object(
                source,
                cmd.out,
                name=cmd.name,
                mass_kg=cmd.mass_kg,
                density=cmd.density,
                template_points=cmd.template_points,
                seed=cmd.seed,
                coacd_threshold=cmd.coacd_threshold,
                max_parts=cmd.max_parts,
                params=params or None,
                randomize=not cmd.nominal,
            )
        except VaicError as exc:
            failed.append((source, str(exc)))
            continue
        except Exception as exc:  # a library failure: one line, never a traceback
            failed.append((source, f"unexpected {type(exc).__name__}: {exc}"))
            continue
        notes = list(asset.repairs)
        table.add_row(
            asset.name,
            asset.kind,
            _fmt_mass(asset.mass_kg),
            str(asset.num_collision_parts),
            str(asset.template_points),
            "; ".join(notes) if notes else "",
        )
        for warning in asset.warnings:
            err.print(
                Text.assemble(("warning", "yellow"), f" {asset.name}: {warning}"), soft_wrap=True
            )
    if table.row_count:
        console.print(table)
    for source, message in failed:
        _fail(err, source, message)
    built = len(cmd.inputs) - len(failed)
    console.print(f"{built} built, {len(failed)} failed -> {cmd.out}/")
    return 1 if failed else 0


def _list(cmd: ObjectsCommand, console) -> int:
    from rich.table import Table

    from hoidata.objects.library import list_objects

    folders = [Path(i) for i in cmd.inputs] or [cmd.out]
    assets = [a for folder in folders for a in list_objects(folder)]
    if cmd.json:
        print(json.dumps([_summary(a) for a in assets], indent=2))
        return 0
    if not assets:
        console.print(f"no objects in {', '.join(map(str, folders))}")
        return 0
    table = Table(title=", ".join(f"{f}/" for f in folders))
    for column in ("name", "kind", "mass kg", "collision parts", "template", "source"):
        table.add_column(column)
    for a in assets:
        table.add_row(
            a.name,
            a.kind,
            _fmt_mass(a.mass_kg),
            str(a.num_collision_parts),
            str(a.template_points),
            a.source,
        )
    console.print(table)
    return 0


def _show(cmd: ObjectsCommand, console, err) -> int:
    from rich.table import Table

    from hoidata.objects.library import find_object

    if not cmd.inputs:
        raise ConfigError("show needs at least one object name or asset folder")
    failed = 0
    shown = []
    for item in cmd.inputs:
        try:
            asset = find_object(cmd.out, item)
        except VaicError as exc:
            _fail(err, item, str(exc))
            failed += 1
            continue
        if cmd.json:
            shown.append(dict(asset.meta))
            continue
        table = Table(title=str(asset.folder), show_header=False)
        for key, value in asset.meta.items():
            if key == "param_ranges":
                continue
            if key == "params" and isinstance(value, dict):
                ranges = asset.meta.get("param_ranges", {})
                for pk, pv in value.items():
                    lo_hi = ranges.get(pk)
                    suffix = f"  (range {lo_hi[0]:g}-{lo_hi[1]:g})" if lo_hi else ""
                    table.add_row(f"params.{pk}", f"{pv:.6g}{suffix}")
                continue
            table.add_row(key, value if isinstance(value, str) else json.dumps(value))
        console.print(table)
    if cmd.json:
        print(json.dumps(shown[0] if len(shown) == 1 else shown, indent=2))
    return 1 if failed else 0


def run_objects(cmd: ObjectsCommand) -> int:
    """Run `vaic objects`; returns the exit code: 0 ok, 1 some input failed, 2 bad
    options or an unusable library folder (one error line on stderr)."""
    from rich.console import Console

    console = Console(width=max(Console().width, 120))
    err = Console(stderr=True, width=max(Console().width, 120))
    try:
        if cmd.action == "build":
            return _build(cmd, console, err)
        if cmd.action == "list":
            return _list(cmd, console)
        if cmd.action == "show":
            return _show(cmd, console, err)
        raise ConfigError(f"unknown action {cmd.action!r}; expected build, list or show")
    except VaicError as exc:
        print(f"vaic: error: {exc}", file=sys.stderr)
        return 2
