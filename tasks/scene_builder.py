"""Turn a `FactoryPlan` into mesh files (cached) and into a SAPIEN/ManiSkill scene.

Meshes are generated from the prop library with trimesh, merged per (region, colour) for rendering
(a few dozen draw calls instead of a thousand) and written once per plan to a cache directory; the
collision geometry is one convex piece per prop part, in one multi-object file per region, so SAPIEN
loads each part as its own convex shape.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import trimesh

from factorynav.tasks import factory_plan as fp
from factorynav.tasks import props as prop_lib

ASSET_VERSION = 1


def cache_root() -> Path:
    return Path(os.environ.get("FACTORYNAV_CACHE", Path.home() / ".cache" / "factorynav"))


def _color_key(rgba) -> str:
    return "".join(f"{int(round(c * 255)):02x}" for c in rgba)


def _placed_parts(plan: fp.FactoryPlan):
    """(group, part mesh in world frame, colour) for every wall, floor, door frame and prop part."""
    for w in plan.walls:
        (cx, cy), (sx, sy) = w.center, w.size
        m = trimesh.creation.box(extents=(sx, sy, w.height))
        m.apply_translation((cx, cy, w.height / 2))
        color = prop_lib.CHANNEL_FRAME_COLOR if w.kind == "door_frame" else prop_lib.WALL_COLOR
        yield "walls", m, color
    for p in plan.props:
        tf = trimesh.transformations.rotation_matrix(p.yaw, (0, 0, 1))
        tf[:3, 3] = (p.x, p.y, 0.0)
        for part in prop_lib.prop_parts(p.kind):
            m = part.mesh.copy()
            m.apply_transform(tf)
            yield f"region{p.region}", m, part.color


def _write_assets(plan: fp.FactoryPlan, out: Path) -> dict:
    visuals: dict[tuple[str, str], list[trimesh.Trimesh]] = {}
    colors: dict[str, tuple] = {}
    collisions: dict[str, list[trimesh.Trimesh]] = {}
    for group, mesh, rgba in _placed_parts(plan):
        key = _color_key(rgba)
        colors[key] = rgba
        visuals.setdefault((group, key), []).append(mesh)
        collisions.setdefault(group, []).append(mesh)
    manifest = {"version": ASSET_VERSION, "plan_hash": plan.content_hash, "visual": [], "collision": [],
                "floors": []}
    for (group, key), meshes in sorted(visuals.items()):
        merged = trimesh.util.concatenate(meshes)
        merged.unmerge_vertices()  # flat shading: each face keeps its own normal
        name = f"visual_{group}_{key}.obj"
        merged.export(out / name, include_normals=True)
        manifest["visual"].append({"file": name, "group": group, "rgba": list(colors[key])})
    for group, meshes in sorted(collisions.items()):
        scene = trimesh.Scene()
        for i, m in enumerate(meshes):
            scene.add_geometry(m.convex_hull, geom_name=f"{group}_{i:04d}")
        name = f"collision_{group}.obj"
        scene.export(out / name)
        manifest["collision"].append({"file": name, "group": group, "pieces": len(meshes)})
    for r in plan.regions:
        x0, y0, x1, y1 = r.bounds
        manifest["floors"].append({"region": r.index, "center": [(x0 + x1) / 2, (y0 + y1) / 2],
                                   "half_size": [(x1 - x0) / 2, (y1 - y0) / 2],
                                   "rgba": list(prop_lib.FLOOR_COLORS[r.theme])})
    return manifest


def ensure_assets(plan: fp.FactoryPlan) -> tuple[Path, dict]:
    """Mesh files for `plan`, generated on first use and cached (safe under parallel workers)."""
    final = cache_root() / "assets" / f"v{ASSET_VERSION}-{plan.content_hash}"
    manifest_path = final / "manifest.json"
    if manifest_path.exists():
        return final, json.loads(manifest_path.read_text())
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".building-", dir=final.parent))
    try:
        manifest = _write_assets(plan, tmp)
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        try:
            os.rename(tmp, final)  # atomic: a concurrent builder either wins or finds ours
        except OSError:
            if not manifest_path.exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final, json.loads(manifest_path.read_text())


def build_factory(scene, plan: fp.FactoryPlan):
    """Add the static factory to a ManiSkill scene (every sub-scene on the GPU backend).

    The floor is visual only: the base's virtual joints hold it at floor height, so any contact the
    base reports is a real collision with a wall or a prop.
    """
    import sapien

    folder, manifest = ensure_assets(plan)
    builder = scene.create_actor_builder()
    for v in manifest["visual"]:
        builder.add_visual_from_file(str(folder / v["file"]),
                                     material=sapien.render.RenderMaterial(base_color=v["rgba"]))
    for c in manifest["collision"]:
        builder.add_multiple_convex_collisions_from_file(str(folder / c["file"]))
    for f in manifest["floors"]:
        cx, cy = f["center"]
        hx, hy = f["half_size"]
        builder.add_box_visual(sapien.Pose([cx, cy, -0.01]), half_size=[hx, hy, 0.01],
                               material=sapien.render.RenderMaterial(base_color=f["rgba"]))
    builder.initial_pose = sapien.Pose()
    return builder.build_static(name="factory")


def count_collision_pieces(manifest: dict) -> int:
    return int(sum(c["pieces"] for c in manifest["collision"]))



