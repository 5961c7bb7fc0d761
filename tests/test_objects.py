"""The object library: mesh assets, procedural objects, scenes with the G1, the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from hoidata.errors import ConfigError, InputError, MeshError
from hoidata.objects import (
    attach_to_scene,
    build_object,
    list_objects,
    load_object,
    scene_with_object,
)
from hoidata.objects import library as library_module
from hoidata.objects.mesh_asset import repair_mesh
from hoidata.objects.procedural import (
    MASS_FIELD,
    PARAMS_TYPES,
    PROCEDURAL_KINDS,
    make_object,
    param_ranges,
    sample_params,
)
from hoidata.robot import RobotSource, robot_spec

LARGEBOX = Path(__file__).resolve().parents[2] / "shared" / "data" / "omomo" / "largebox.obj"
HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)


def _hidden(folder: Path) -> list[Path]:
    """Temporary leftovers: hidden files or folders, '.tmp' names, anywhere below."""
    return [p for p in folder.rglob("*") if p.name.startswith(".") or ".tmp" in p.name]


def _write_obj(path: Path, vertices, faces) -> Path:
    lines = [f"v {x} {y} {z}" for x, y, z in np.asarray(vertices, dtype=float)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, dtype=int)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _floor_world(asset, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    library_module.add_floor(spec)
    attach_to_scene(spec, asset, pos, quat)
    return spec.compile()


def _hinge_qpos(model: mujoco.MjModel, data: mujoco.MjData, word: str) -> np.ndarray:
    ids = [
        j for j in range(model.njnt) if model.jnt_type[j] == HINGE and word in model.joint(j).name
    ]
    return np.array([data.qpos[model.jnt_qposadr[j]] for j in ids])


def _mesh_verts(model: mujoco.MjModel, geom: int) -> slice:
    mesh = model.geom_dataid[geom]
    start = model.mesh_vertadr[mesh]
    return slice(start, start + model.mesh_vertnum[mesh])


def _push(model: mujoco.MjModel, speed_mps: float, seconds: float):
    """Start the first free body at `speed_mps` along +x; simulate; (data, min z seen)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    data.qvel[0] = speed_mps
    start = _hinge_qpos(model, data, "wheel")
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return data, start


@pytest.fixture(scope="module")
def largebox_asset(tmp_path_factory):
    out = tmp_path_factory.mktemp("objects")
    return build_object(LARGEBOX, out, mass_kg=4.0)


@pytest.fixture(scope="module")
def g1_spec_factory():
    def make():
        return robot_spec(RobotSource())

    return make


# --- mesh objects --------------------------------------------------------------------


@pytest.mark.slow
def test_largebox_builds_into_an_asset(largebox_asset):
    a = largebox_asset
    assert a.name == "largebox" and a.kind == "mesh"
    folder = a.folder
    names = sorted(p.name for p in folder.iterdir())
    assert "largebox.xml" in names and "template.npy" in names and "object.json" in names
    assert "largebox_visual.obj" in names
    assert a.num_collision_parts >= 1
    assert len([n for n in names if n.startswith("largebox_collision_")]) == a.num_collision_parts
    # Not watertight: used with a warning, mass properties from the hull.
    assert any("not watertight" in w for w in a.warnings)
    assert a.meta["mass_source"] == "convex_hull" and a.density_kg_m3 is None
    assert a.mass_kg == pytest.approx(4.0)
    extent = np.array(a.bbox_max_m) - np.array(a.bbox_min_m)
    np.testing.assert_allclose(extent, [0.471, 0.459, 0.408], atol=0.01)
    template = a.template()
    assert template.shape == (256, 3)
    assert np.all(template >= np.array(a.bbox_min_m) - 1e-6)
    assert np.all(template <= np.array(a.bbox_max_m) + 1e-6)
    meta = json.loads((folder / "object.json").read_text())
    assert meta["template"] == {"file": "template.npy", "num_points": 256, "seed": 0}
    assert meta["num_collision_parts"] == a.num_collision_parts and meta["repairs"]
    assert _hidden(folder.parent) == []

    model = mujoco.MjModel.from_xml_path(str(a.xml_path))  # alone, from its own folder
    body = model.body("largebox").id
    assert model.body_mass[body] == pytest.approx(4.0)
    assert int(model.jnt_type[0]) == int(mujoco.mjtJoint.mjJNT_FREE)
    groups = {int(model.geom_group[g]): int(model.geom_contype[g]) for g in range(model.ngeom)}
    assert groups[2] == 0 and groups[3] == 1  # visual without contacts, collision with
    # Explicit inertia equals the metadata's tensor.
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    rot = rot.reshape(3, 3)
    np.testing.assert_allclose(
        rot @ np.diag(model.body_inertia[body]) @ rot.T, a.inertia_kg_m2, atol=1e-7
    )


@pytest.mark.slow
def test_largebox_compiles_with_g1_and_rests_on_the_floor(largebox_asset, g1_spec_factory):
    base = g1_spec_factory().compile()
    spec = g1_spec_factory()
    library_module.add_floor(spec)
    body = attach_to_scene(spec, largebox_asset, (1.0, 0.0, 0.5))
    assert body.name == "largebox"
    model = spec.compile()
    assert model.nq == base.nq + 7 and model.nbody == base.nbody + 1
    assert model.body("largebox").mass[0] == pytest.approx(4.0)
    assert model.joint("largebox_root").type[0] == int(mujoco.mjtJoint.mjJNT_FREE)

    # Dropped alone onto the floor it comes to rest on it, not through it. (Its scanned
    # bottom is not flat: it settles slightly tilted, so compare its lowest point.)
    world = _floor_world(largebox_asset, (0.0, 0.0, largebox_asset.rest_height_m + 0.2))
    data = mujoco.MjData(world)
    for _ in range(int(1.5 / world.opt.timestep)):
        mujoco.mj_step(world, data)
    assert np.linalg.norm(data.qvel) < 0.02
    assert 0.1 < data.qpos[2] < largebox_asset.rest_height_m + 0.005
    lowest = min(
        (data.geom_xmat[g].reshape(3, 3) @ world.mesh_vert[_mesh_verts(world, g)].T).T[:, 2].min()
        + data.geom_xpos[g][2]
        for g in range(world.ngeom)
        if world.geom_group[g] == 3
    )
    assert abs(lowest) < 0.003


def test_box_mesh_mass_and_inertia_from_density(tmp_path):
    extents = np.array([0.4, 0.3, 0.2])
    path = tmp_path / "crate.stl"
    trimesh.creation.box(extents=extents).export(path)
    a = build_object(path, tmp_path / "lib", density=500.0, template_points=64)
    mass = 500.0 * extents.prod()
    x, y, z = extents
    expected = mass / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
    assert a.mass_kg == pytest.approx(mass, rel=1e-6)
    assert a.density_kg_m3 == pytest.approx(500.0)
    # STL stores float32 vertices: relative errors of 1e-7.
    np.testing.assert_allclose(np.diag(a.inertia_kg_m2), expected, rtol=1e-6)
    np.testing.assert_allclose(a.com_m, 0.0, atol=1e-9)
    assert a.warnings == () and a.meta["watertight"] and a.num_collision_parts == 1
    model = a.compile()
    assert model.body_mass[1] == pytest.approx(mass, rel=1e-6)
    np.testing.assert_allclose(np.sort(model.body_inertia[1]), np.sort(expected), rtol=1e-6)
    assert a.template().shape == (64, 3)

    # A given mass wins over the density; the inertia scales with it.
    b = build_object(path, tmp_path / "lib", name="crate2", mass_kg=2.0, density=500.0)
    assert b.mass_kg == pytest.approx(2.0) and b.density_kg_m3 is None
    np.testing.assert_allclose(np.diag(b.inertia_kg_m2), expected * 2.0 / mass, rtol=1e-6)
    assert [o.name for o in list_objects(tmp_path / "lib")] == ["crate", "crate2"]


@pytest.mark.slow
def test_concave_mesh_gets_several_capped_convex_parts(tmp_path):
    ring = trimesh.creation.annulus(r_min=0.1, r_max=0.2, height=0.1, sections=32)
    path = tmp_path / "ring.obj"
    ring.export(path)
    a = build_object(path, tmp_path / "lib", mass_kg=1.0, template_points=32)
    assert a.meta["collision_method"] == "coacd" and 2 <= a.num_collision_parts <= 16
    capped = build_object(path, tmp_path / "lib", mass_kg=1.0, max_parts=2, template_points=32)
    assert capped.num_collision_parts <= 2
    # Rebuilding replaced the folder: no stale collision files of the first build.
    files = sorted(p.name for p in capped.folder.glob("ring_collision_*.obj"))
    assert len(files) == capped.num_collision_parts
    assert capped.compile().ngeom == 1 + capped.num_collision_parts
    assert _hidden(tmp_path / "lib") == []


def test_repairs_are_reported(tmp_path):
    box = trimesh.creation.box(extents=[0.2, 0.2, 0.2])
    faces = box.faces.copy()
    faces[:3] = faces[:3, ::-1]  # wrong winding
    # Unmerged vertices (every face its own corners) and a duplicate face.
    vertices = box.vertices[faces].reshape(-1, 3)
    tri = np.arange(len(vertices)).reshape(-1, 3)
    tri = np.vstack([tri, tri[:1]])
    repaired = repair_mesh(vertices, tri)
    text = " ".join(repaired.repairs)
    assert "merged" in text and "duplicate faces" in text and "winding" in text
    assert repaired.watertight and repaired.warnings == []
    assert trimesh.Trimesh(repaired.vertices, repaired.faces).volume == pytest.approx(0.008)
    inside_out = repair_mesh(box.vertices, box.faces[:, ::-1])
    assert inside_out.repairs == ["turned 12 inward-facing faces outwards"]
    assert trimesh.Trimesh(inside_out.vertices, inside_out.faces).volume > 0


def test_nonmanifold_mesh_gives_mesh_error(tmp_path):
    # Three triangles on one edge (a fin) and a flat sheet below them.
    vertices = [
        [0, 0, 0],
        [1, 0, 0],
        [0.5, 1, 0.2],
        [0.5, -1, 0.2],
        [0.5, 0, 1],
        [0, 0, -1],
        [1, 0, -1],
        [1, 1, -1],
        [0, 1, -1],
    ]
    faces = [[0, 1, 2], [0, 1, 3], [0, 1, 4], [5, 6, 7], [5, 7, 8]]
    path = _write_obj(tmp_path / "fin.obj", vertices, faces)
    with pytest.raises(MeshError) as err:
        build_object(path, tmp_path / "lib")
    message = str(err.value)
    assert str(path) in message and "non-manifold edges: 1" in message
    assert "not watertight after repair" in message
    assert not (tmp_path / "lib" / "fin").exists()
    assert not (tmp_path / "lib").exists() or _hidden(tmp_path / "lib") == []


def test_zero_volume_mesh_gives_mesh_error(tmp_path):
    grid = np.array([[x, y, 0.0] for x in range(3) for y in range(3)], dtype=float)
    faces = []
    for i in range(2):
        for j in range(2):
            a, b, c, d = 3 * i + j, 3 * i + j + 1, 3 * (i + 1) + j, 3 * (i + 1) + j + 1
            faces += [[a, c, b], [b, c, d]]
    path = _write_obj(tmp_path / "sheet.obj", grid, faces)
    with pytest.raises(MeshError, match="zero volume") as err:
        build_object(path, tmp_path / "lib")
    assert str(path) in str(err.value)


def test_failed_build_keeps_the_previous_asset_and_leaves_no_temp_files(tmp_path, monkeypatch):
    first = build_object("box", tmp_path, name="crate", template_points=16)
    before = first.xml_path.read_text()

    def reject(path):
        raise MeshError("rejected for the test", path=path)

    monkeypatch.setattr(library_module, "_check_compiles", reject)
    with pytest.raises(MeshError, match="rejected"):
        build_object("box", tmp_path, name="crate", seed=5, template_points=16)
    assert load_object(tmp_path / "crate").xml_path.read_text() == before
    assert _hidden(tmp_path) == []


# --- procedural objects --------------------------------------------------------------


@pytest.mark.parametrize("kind", PROCEDURAL_KINDS)
def test_sampled_parameters_lie_in_their_ranges(kind):
    ranges = param_ranges(kind)
    fields = {f.name for f in dataclasses.fields(PARAMS_TYPES[kind])}
    assert set(ranges) == fields
    for seed in range(200):
        params = sample_params(kind, seed)
        for key, (low, high) in ranges.items():
            assert low <= getattr(params, key) <= high, (seed, key)
    assert sample_params(kind, 7) == sample_params(kind, 7)
    assert sample_params(kind, 7) != sample_params(kind, 8)
    nominal = sample_params(kind)
    for key, (low, high) in ranges.items():
        assert low <= getattr(nominal, key) <= high, key


@pytest.mark.parametrize("kind", PROCEDURAL_KINDS)
def test_procedural_objects_compile_and_carry_the_sampled_mass(kind):
    for seed in range(5):
        obj = make_object(kind, rng=seed)
        model = obj.spec.compile()
        mass = getattr(obj.params, MASS_FIELD[kind])
        assert model.body_mass[model.body(obj.name).id] == pytest.approx(mass)
        assert int(model.jnt_type[0]) == int(mujoco.mjtJoint.mjJNT_FREE)
        collision = model.geom_group == 3
        assert collision.any() and np.all(model.geom_contype[~collision] == 0)


def test_procedural_paper_mass_ranges():
    assert param_ranges("box")["mass_kg"] == (1.0, 2.0)
    assert param_ranges("cart")["body_mass_kg"] == (11.0, 13.0)
    assert param_ranges("skateboard")["deck_mass_kg"] == (2.0, 5.0)


def test_procedural_explicit_parameters_and_errors(tmp_path):
    a = build_object("cart", tmp_path, params={"wheel_radius_m": 0.06}, mass_kg=12.5)
    assert a.params["wheel_radius_m"] == 0.06 and a.params["body_mass_kg"] == 12.5
    assert a.name == "cart_000" and a.warnings == ()
    light = build_object("cart", tmp_path, name="light_cart", mass_kg=3.0, randomize=False)
    assert any("outside its randomization range" in w for w in light.warnings)
    assert light.params["length_m"] == PARAMS_TYPES["cart"]().length_m
    with pytest.raises(ConfigError, match="unknown box parameter"):
        build_object("box", tmp_path, params={"wheel_radius_m": 0.1})
    with pytest.raises(ConfigError, match="must be > 0"):
        sample_params("box", length_m=-1.0)
    with pytest.raises(ConfigError, match="unknown procedural object"):
        sample_params("sofa")


@pytest.mark.slow
def test_procedural_assets_compile_with_g1(tmp_path, g1_spec_factory):
    base = g1_spec_factory().compile()
    assets = [build_object(kind, tmp_path, seed=3, template_points=64) for kind in PROCEDURAL_KINDS]
    for a in assets:
        assert a.template().shape == (64, 3)
        lo, hi = np.array(a.bbox_min_m), np.array(a.bbox_max_m)
        assert np.all(a.template() >= lo - 1e-6) and np.all(a.template() <= hi + 1e-6)
        assert a.meta["params"] and a.meta["param_ranges"]
    spec = scene_with_object(assets[0], pos=(1.0, 0.0, assets[0].rest_height_m))
    attach_to_scene(spec, assets[1], (0.0, 1.5, 0.0))
    attach_to_scene(spec, assets[2], (0.0, -1.5, 0.0))
    attach_to_scene(spec, assets[2], (-1.5, -1.5, 0.0), prefix="spare/")
    with pytest.raises(ConfigError, match="already has a body"):
        attach_to_scene(spec, assets[2], (2.0, 2.0, 0.0))
    model = spec.compile()
    # Box: free joint; cart: free + 4 wheels; skateboard (twice): free + 2 trucks + 4 wheels.
    assert model.nq == base.nq + 7 + (7 + 4) + 2 * (7 + 6)
    assert model.body("cart_003_wheel_fl").id > 0 and model.body("spare/skateboard_003").id > 0
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all()


def test_attach_as_mocap(tmp_path):
    a = build_object("box", tmp_path, template_points=16)
    spec = mujoco.MjSpec()
    attach_to_scene(spec, a, (0.0, 0.0, 1.0), mocap=True)
    model = spec.compile()
    assert model.nmocap == 1 and model.njnt == 0


# --- physics -------------------------------------------------------------------------


def test_cart_rolls_farther_than_a_box(tmp_path):
    cart = build_object("cart", tmp_path, randomize=False, template_points=16)
    model = _floor_world(cart, (0.0, 0.0, cart.rest_height_m))
    data, wheels0 = _push(model, 1.0, 1.5)
    cart_travel = data.qpos[0]
    spin = np.abs(_hinge_qpos(model, data, "wheel") - wheels0)
    assert np.all(spin > 5.0)  # every wheel rolled, about travel / radius
    assert cart_travel > 0.6 and abs(data.qpos[1]) < 0.01
    assert np.allclose(data.qpos[3:7], [1, 0, 0, 0], atol=0.02)  # upright, heading kept

    box = build_object("box", tmp_path, mass_kg=cart.mass_kg, randomize=False, template_points=16)
    model = _floor_world(box, (0.0, 0.0, box.rest_height_m))
    data, _ = _push(model, 1.0, 1.5)
    assert data.qpos[0] < cart_travel / 3


def test_skateboard_glides_and_its_wheels_spin(tmp_path):
    board = build_object("skateboard", tmp_path, seed=1, template_points=16)
    model = _floor_world(board, (0.0, 0.0, board.rest_height_m))
    data, wheels0 = _push(model, 2.0, 1.5)
    assert data.qpos[0] > 2.0 and abs(data.qpos[1]) < 0.02
    assert np.all(np.abs(_hinge_qpos(model, data, "wheel") - wheels0) > 50.0)
    assert data.qvel[0] > 1.0  # still gliding
    assert np.allclose(data.qpos[3:7], [1, 0, 0, 0], atol=0.02)


def test_dropped_box_comes_to_rest_on_the_floor(tmp_path):
    box = build_object("box", tmp_path, seed=2, template_points=16)
    half = box.params["height_m"] / 2
    model = _floor_world(box, (0.0, 0.0, half + 0.5))
    data = mujoco.MjData(model)
    lowest = np.inf
    for _ in range(int(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        lowest = min(lowest, data.qpos[2])
    assert data.qpos[2] == pytest.approx(half, abs=0.005)
    assert lowest > half - 0.03  # never sank through
    assert np.linalg.norm(data.qvel) < 0.01


# --- library and CLI -----------------------------------------------------------------


def test_load_object_errors(tmp_path):
    with pytest.raises(InputError, match="not an object asset folder"):
        load_object(tmp_path)
    with pytest.raises(InputError, match="objects folder not found"):
        list_objects(tmp_path / "missing")
    a = build_object("box", tmp_path, template_points=16)
    (a.folder / "object.json").write_text("{not json")
    with pytest.raises(InputError, match="could not read"):
        load_object(a.folder)
    with pytest.raises(ConfigError, match="invalid object name"):
        build_object("box", tmp_path, name="../evil")
    with pytest.raises(MeshError, match="not a procedural object"):
        build_object(tmp_path / "nothing.obj", tmp_path)


def test_template_is_deterministic(tmp_path):
    a = build_object("skateboard", tmp_path / "a", seed=4, template_points=32)
    b = build_object("skateboard", tmp_path / "b", seed=4, template_points=32)
    np.testing.assert_array_equal(a.template(), b.template())
    assert a.params == b.params


def test_cli_build_list_show(tmp_path, capsys):
    import tyro

    from vaic.objects_cli import ObjectsCommand, run_objects

    out = tmp_path / "lib"
    cmd = tyro.cli(
        ObjectsCommand,
        args=["build", "box", str(tmp_path / "missing.obj"), "--out", str(out), "--seed", "1"],
    )
    assert run_objects(cmd) == 1
    captured = capsys.readouterr()
    assert "box_001" in captured.out and "1 built, 1 failed" in captured.out
    failed = [line for line in captured.err.splitlines() if line.startswith("failed")]
    assert len(failed) == 1 and "missing.obj" in failed[0] and "Traceback" not in captured.err

    assert run_objects(ObjectsCommand(action="list", out=out, json=True)) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [o["name"] for o in listed] == ["box_001"]
    assert run_objects(ObjectsCommand(action="show", inputs=("box_001",), out=out, json=True)) == 0
    assert json.loads(capsys.readouterr().out)["kind"] == "box"
    assert run_objects(ObjectsCommand(action="show", inputs=("nope",), out=out)) == 1
    assert "no object 'nope'" in capsys.readouterr().err
    bad = ObjectsCommand(action="build", inputs=("box",), out=out, template_points=0)
    assert run_objects(bad) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--template-points" in err
    assert run_objects(ObjectsCommand(action="list", out=tmp_path / "none")) == 2


def test_cli_build_two_inputs_of_one_name_keeps_the_first(tmp_path, capsys):
    """`build a/box.stl b/box.ply`: both are named 'box'; the second must not silently
    replace the first (it is reported as failed, exit code 1)."""
    from vaic.objects_cli import ObjectsCommand, run_objects

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    trimesh.creation.box(extents=(0.3, 0.2, 0.1)).export(tmp_path / "a" / "box.stl")
    trimesh.creation.box(extents=(0.6, 0.2, 0.1)).export(tmp_path / "b" / "box.ply")
    out = tmp_path / "lib"
    inputs = (str(tmp_path / "a" / "box.stl"), str(tmp_path / "b" / "box.ply"))
    assert run_objects(ObjectsCommand(action="build", inputs=inputs, out=out)) == 1
    captured = capsys.readouterr()
    assert "1 built, 1 failed" in captured.out
    failed = [line for line in captured.err.splitlines() if line.startswith("failed")]
    assert len(failed) == 1 and "box.ply" in failed[0] and "'box'" in failed[0]
    assert load_object(out / "box").source == str((tmp_path / "a" / "box.stl").resolve())
