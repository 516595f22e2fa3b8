"""The one-pass renderer against pyrender's own pipeline on a generated scene: the same instance
masks and depth as pyrender's segmentation pass, frames unchanged by per-instance culling, and
--antialias changing colour only."""

import numpy as np
import pytest

from simgen.build import (
    camera_for,
    generate_scene,
    instances_from_dict,
    lights_from_dict,
    plan_from_dict,
    scene_to_dict,
)
from simgen.config import BuildOptions, load_preset
from simgen.light import frame_lighting

OPTS = BuildOptions(rooms=1, seed=1, sequences=1, frames=6, width=96, height=72)


@pytest.fixture(scope="module")
def scene():
    preset = load_preset("default")
    gen = generate_scene(preset, OPTS)
    data = scene_to_dict(gen, preset, OPTS)
    camera = camera_for(OPTS, preset.trajectory.hfov_deg)
    colours = {t: (tuple(fc), tuple(wc)) for t, (fc, wc) in data["room_colours"].items()}
    args = (plan_from_dict(data), instances_from_dict(data), colours, lights_from_dict(data),
            camera)
    lights = [frame_lighting(gen.sequences[0]["_profile"], gen.lights, i, len(gen.poses[0]))
              for i in range(len(gen.poses[0]))]
    return gen, camera, args, gen.poses[0], lights


def render_all(args, poses, lights, **kwargs):
    from simgen.render import SceneRenderer

    r = SceneRenderer(*args, **kwargs)
    try:
        return [r.render(p, lt) for p, lt in zip(poses, lights, strict=True)]
    finally:
        r.close()


def pyrender_reference(gen, camera, poses):
    """Ids and depth from pyrender's stock segmentation pass: one node per instance and room
    structure, ids as 24-bit colours."""
    import pyrender

    from simgen.geometry import CV_TO_GL
    from simgen.render import _coloured_mesh, _import_pyrender, instance_mesh, room_structure_mesh

    _import_pyrender()
    material = pyrender.MetallicRoughnessMaterial(alphaMode="OPAQUE")
    scene = pyrender.Scene(bg_color=[0, 0, 0, 0])
    seg = {}
    colours = {rp.type: (rp.floor_colour, rp.wall_colour)
               for rp in load_preset("default").room_programs}
    for room in gen.plan.rooms:
        mesh = room_structure_mesh(room, list(gen.plan.walls), *colours[room.type])
        seg[scene.add(_coloured_mesh(pyrender, mesh, material))] = (0, 0, 0)
    for inst in gen.instances:
        node = scene.add(_coloured_mesh(pyrender, instance_mesh(inst), material), pose=inst.pose)
        seg[node] = (inst.id & 255, inst.id >> 8, 0)
    cam = scene.add(pyrender.IntrinsicsCamera(camera.fx, camera.fy, camera.cx + 0.5,
                                              camera.cy + 0.5, znear=0.05, zfar=60.0))
    r = pyrender.OffscreenRenderer(camera.width, camera.height)
    out = []
    try:
        for pose in poses:
            scene.set_pose(cam, pose @ CV_TO_GL)
            colour, depth = r.render(scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg)
            out.append((colour[..., 0].astype(np.uint16) | (colour[..., 1].astype(np.uint16) << 8),
                        depth))
    finally:
        r.delete()
    return out


def test_masks_and_depth_match_pyrenders_segmentation_pass(scene):
    gen, camera, args, poses, lights = scene
    ours = render_all(args, poses, lights)
    theirs = pyrender_reference(gen, camera, poses)
    assert all(frame.instance.any() for frame in ours)  # furniture in view
    for frame, (ids, depth) in zip(ours, theirs, strict=True):
        # the same fragments win, up to rounding of the two projections at a few edge pixels
        assert (frame.instance == ids).mean() > 0.998
        both = (frame.instance == ids) & (depth > 0)
        assert ((frame.depth > 0) == (depth > 0)).mean() > 0.998
        err = np.abs(frame.depth - depth)[both]
        # pyrender inverts a 24-bit depth buffer; ours is the camera z itself
        assert np.percentile(err, 99) < 1e-3 and np.median(err) < 1e-4
        counts = np.bincount(frame.instance.ravel())
        assert frame.visible == {i: int(c) for i, c in enumerate(counts) if i and c}


def test_culling_changes_nothing_but_the_work(scene):
    _, _, args, poses, lights = scene
    culled = render_all(args, poses, lights)
    everything = render_all(args, poses, lights, cull=False)
    for a, b in zip(culled, everything, strict=True):
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.instance, b.instance)
        assert np.array_equal(a.depth, b.depth)
    assert sum(a.pieces_drawn for a in culled) < sum(b.pieces_drawn for b in everything)


def test_antialias_smooths_colour_and_leaves_ids_and_depth_exact(scene):
    _, _, args, poses, lights = scene
    plain = render_all(args, poses[:2], lights[:2])
    smooth = render_all(args, poses[:2], lights[:2], antialias=True)
    for a, b in zip(plain, smooth, strict=True):
        assert np.array_equal(a.instance, b.instance)
        assert np.array_equal(a.depth, b.depth)
        diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(axis=2)
        assert 0 < (diff > 0).mean() < 0.2  # edges only
