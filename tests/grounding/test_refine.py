"""grounding.refine: located centres refined from depth and colour (synthetic cameras; the committed
grounder on rendered scenes is in test_committed_grounders.py)."""
import numpy as np
import pytest

from sim.cameras import scene_points
from grounding.refine import (RefineConfig, reference_colours, refine_cached, refine_centres,
                              table_height)

TABLE = (220, 190, 150)


def overhead(boxes, size=128, height=0.6, fov=0.9):
    """(rgb, depth, K, X_WC) of a pinhole camera `height` m above the table's origin looking straight
    down (its x along world x, its y along world -y), seeing axis-aligned boxes (centre xy, half side,
    top z, colour) on a table at z = 0."""
    f = size / 2 / np.tan(fov / 2)
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, -1.0, -1.0])
    X[2, 3] = height
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    wx, wy = (u - size / 2) / f, -(v - size / 2) / f          # world direction per unit depth
    depth = np.full((size, size), height, np.float32)
    rgb = np.empty((size, size, 3), np.uint8)
    rgb[:] = TABLE
    for (cx, cy), half, top, colour in boxes:
        d = height - top
        hit = (np.abs(wx * d - cx) <= half) & (np.abs(wy * d - cy) <= half)
        depth[hit] = d
        rgb[hit] = colour
    return rgb[None], depth[None], K[None], X[None]


def reference(colour, size=32):
    """A reference image: the object's colour (shaded in two tones) on a grey backdrop."""
    ref = np.full((size, size, 3), 128, np.uint8)
    ref[8:24, 8:24] = colour
    ref[16:24, 8:24] = (np.array(colour) * 0.7).astype(np.uint8)
    return ref


def test_reference_colours_leave_out_the_backdrop():
    palette = reference_colours(reference((200, 30, 30)))
    assert len(palette) == 2 and (np.abs(palette - 128).max(1) > 40).all()


def test_scene_points_back_project_the_table_and_box_tops():
    rgb, depth, K, X = overhead([((0.05, -0.02), 0.02, 0.04, (200, 30, 30))])
    points, colours = scene_points(rgb, depth, K, X)
    assert points.shape == (128 * 128, 3) and colours.shape == points.shape
    red = (colours == (200, 30, 30)).all(1)
    assert np.allclose(points[red, 2], 0.04, atol=1e-4) and np.allclose(points[~red, 2], 0.0, atol=1e-4)
    assert np.allclose(points[red, :2].mean(0), (0.05, -0.02), atol=0.003)


def test_a_located_centre_a_centimetre_off_comes_back_to_the_box():
    true = np.array([0.05, -0.02, 0.02])
    rgb, depth, K, X = overhead([((true[0], true[1]), 0.025, 0.04, (200, 30, 30)),
                                 ((-0.1, 0.08), 0.025, 0.04, (30, 30, 200))])
    points, colours = scene_points(rgb, depth, K, X)
    located = np.array([true + (0.009, -0.007, 0.004), [-0.1, 0.08, 0.02]])
    refs = np.stack([reference((200, 30, 30)), reference((30, 30, 200))])
    out, moved = refine_centres(points, colours, refs, located)
    assert moved.all()
    assert np.abs(out[0, :2] - true[:2]).max() < 0.003           # a pixel is about 3.5 mm here
    assert out[0, 2] == located[0, 2]                             # the vertical stays the grounder's
    assert np.abs(out[1, :2] - (-0.1, 0.08)).max() < 0.003


def test_the_part_nearest_the_located_centre_wins_over_a_same_coloured_neighbour():
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.02, 0.04, (30, 160, 30)), ((0.09, 0.0), 0.02, 0.04, (30, 160, 30))])
    points, colours = scene_points(rgb, depth, K, X)
    out, moved = refine_centres(points, colours, reference((30, 160, 30))[None], np.array([[0.075, 0.006, 0.02]]))
    assert moved[0] and np.abs(out[0, :2] - (0.09, 0.0)).max() < 0.003


def test_nothing_of_the_colour_or_too_far_leaves_the_located_centre():
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.02, 0.04, (200, 30, 30))])
    points, colours = scene_points(rgb, depth, K, X)
    located = np.array([[0.01, 0.01, 0.02], [0.0, 0.0, 0.02], [0.0, 0.0, np.nan]])
    refs = np.stack([reference((30, 30, 200)), reference((200, 30, 30)), reference((200, 30, 30))])
    out, moved = refine_centres(points, colours, refs, located + [[0, 0, 0], [0.0, 0.15, 0], [0, 0, 0]],
                                RefineConfig(max_shift=0.1))
    assert not moved.any()                                        # no blue; 15 cm away; not located
    np.testing.assert_array_equal(out[:2], located[:2] + [[0, 0, 0], [0.0, 0.15, 0]])


def test_an_object_coloured_like_the_table_is_found_above_the_table_plane():
    true = np.array([0.04, 0.03, 0.003])         # a 6 mm slab: its top one voxel from the table's points
    rgb, depth, K, X = overhead([((true[0], true[1]), 0.025, 0.006, TABLE)])
    points, colours = scene_points(rgb, depth, K, X)
    assert abs(table_height(points)) < 0.001
    located = (true + (0.01, -0.008, 0.0))[None]
    ref = reference(TABLE)[None]
    out, moved = refine_centres(points, colours, ref, located)
    assert moved[0] and np.abs(out[0, :2] - true[:2]).max() < 0.003
    out, moved = refine_centres(points, colours, ref, located, RefineConfig(table_cut=0.0))
    assert not moved[0]                                          # the table's colour part spans the whole view


def test_an_object_located_far_off_is_found_by_the_wider_search_unless_another_object_holds_the_part():
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.02, 0.04, (200, 30, 30)), ((0.15, 0.1), 0.02, 0.04, (30, 30, 200)),
                                 ((-0.15, -0.1), 0.02, 0.04, (30, 30, 200))])
    points, colours = scene_points(rgb, depth, K, X)
    refs = np.stack([reference((200, 30, 30)), reference((30, 30, 200)), reference((30, 30, 200))])
    located = np.array([[0.13, 0.02, 0.02], [0.15, 0.1, 0.02], [0.03, 0.06, 0.02]])    # 13 and 24 cm off
    out, moved = refine_centres(points, colours, refs, located)
    assert list(moved) == [False, True, False]                   # beyond the local search's reach
    out, moved = refine_centres(points, colours, refs, located, RefineConfig(search=0.3))
    assert moved.all()
    assert np.abs(out[0, :2] - (0.0, 0.0)).max() < 0.003         # the one red part
    assert np.abs(out[2, :2] - (-0.15, -0.1)).max() < 0.003      # the blue part no other object holds,
    assert np.abs(out[1, :2] - (0.15, 0.1)).max() < 0.003        # though the other's is nearer to where it was located
    out, moved = refine_centres(points, colours, refs[:1], located[:1], RefineConfig(search=0.3, search_points=10**6))
    assert not moved[0]                                          # too few points for the search


def test_skipped_kinds_keep_their_located_centre():
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.02, 0.04, (200, 30, 30))])
    points, colours = scene_points(rgb, depth, K, X)
    located = np.array([[0.008, 0.005, 0.02]])
    ref = reference((200, 30, 30))[None]
    assert refine_centres(points, colours, ref, located, types=["block"])[1][0]
    out, moved = refine_centres(points, colours, ref, located, RefineConfig(skip_types=("block",)), ["block"])
    assert not moved[0] and (out == located).all()


def test_a_standing_kind_located_on_a_flat_look_alike_is_sought_where_it_stands():
    """A block located on a pad of its colour (12 cm from the block) refines to the pad's flat part; with
    `stand` and the types given it is found where it stands, outside the usual seed and shift limits."""
    blue = (40, 70, 200)
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.06, 0.002, blue), ((0.12, 0.05), 0.025, 0.05, blue)])
    points, colours = scene_points(rgb, depth, K, X)
    located = np.array([[0.01, 0.0, 0.025], [0.0, 0.0, 0.001]])
    refs = np.stack([reference(blue), reference(blue)])
    out, _ = refine_centres(points, colours, refs, located, types=["block", "pad"])
    assert np.abs(out[0, :2]).max() < 0.01                                         # the pad's part
    config = RefineConfig(stand=0.01)
    out, moved = refine_centres(points, colours, refs, located, config, ["block", "pad"])
    assert moved.all() and np.abs(out[0, :2] - (0.12, 0.05)).max() < 0.003 and np.abs(out[1, :2]).max() < 0.003
    assert np.abs(refine_centres(points, colours, refs, located, config)[0][0, :2]).max() < 0.01   # no types
    out, _ = refine_centres(points, colours, refs, located, config, ["marker", "pad"])   # a flat kind stays
    assert np.abs(out[0, :2]).max() < 0.01


def test_a_flat_kind_located_on_a_standing_look_alike_or_far_off_is_sought_where_it_lies():
    olive = (150, 140, 30)
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.06, 0.002, olive), ((0.13, -0.04), 0.025, 0.05, olive)])
    points, colours = scene_points(rgb, depth, K, X)
    refs = np.stack([reference(olive), reference(olive)])
    config = RefineConfig(stand=0.01)
    on_block = np.array([[0.125, -0.04, 0.001], [0.13, -0.04, 0.025]])       # the pad located on the block
    out, _ = refine_centres(points, colours, refs, on_block, RefineConfig(), ["pad", "block"])
    assert np.abs(out[0, :2] - (0.13, -0.04)).max() < 0.01                   # the block's part
    out, moved = refine_centres(points, colours, refs, on_block, config, ["pad", "block"])
    assert moved.all() and np.abs(out[0, :2]).max() < 0.003 and np.abs(out[1, :2] - (0.13, -0.04)).max() < 0.003
    far = np.array([[-0.04, 0.16, 0.001], [0.13, -0.04, 0.025]])             # 12 cm from the pad's edge: unseeded
    assert not refine_centres(points, colours, refs, far, RefineConfig(), ["pad", "block"])[1][0]
    out, moved = refine_centres(points, colours, refs, far, config, ["pad", "block"])
    assert moved[0] and np.abs(out[0, :2]).max() < 0.003
    # a 2-mm pad coloured like the table merges with it, and above the table plane + table_cut nothing is left
    rgb, depth, K, X = overhead([((0.02, 0.01), 0.06, 0.002, TABLE)])
    points, colours = scene_points(rgb, depth, K, X)
    located = np.array([[0.05, 0.03, 0.001]])
    assert not refine_centres(points, colours, reference(TABLE)[None], located, RefineConfig(), ["pad"])[1][0]
    out, moved = refine_centres(points, colours, reference(TABLE)[None], located, config, ["pad"])
    assert moved[0] and np.abs(out[0, :2] - (0.02, 0.01)).max() < 0.003


def test_bad_arguments_give_clear_errors():
    with pytest.raises(ValueError, match="reference images and no types for"):
        refine_centres(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((1, 4, 4, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="RefineConfig"):
        RefineConfig(voxel=0.0)
    with pytest.raises(ValueError, match="stand"):
        RefineConfig(stand=-0.01)

    class Frames:
        path, episodes = "frames", [{"path": "a.h5", "steps": 3}]

        def __len__(self):
            return 3

    class Scored:
        path, episodes = "scored", [{"path": "b.h5", "steps": 3}]
    with pytest.raises(ValueError, match="frames holds other episodes than the scored cache scored"):
        refine_cached(Frames(), np.zeros((3, 1, 3)), Scored())


def test_parts_measure_each_objects_shape_skipped_kinds_too():
    from grounding.refine import SHAPE_FIELDS, refine_parts
    rgb, depth, K, X = overhead([((0.0, 0.0), 0.02, 0.045, (200, 30, 30)), ((0.1, 0.05), 0.025, 0.033, (30, 30, 200)),
                                 ((-0.08, -0.06), 0.02, 0.006, TABLE)])
    points, colours = scene_points(rgb, depth, K, X)
    refs = np.stack([reference((200, 30, 30)), reference((30, 30, 200)), reference(TABLE)])
    located = np.array([[0.006, 0.004, 0.02], [0.1, 0.05, 0.015], [-0.075, -0.06, 0.002]])
    parts = refine_parts(points, colours, refs, located, RefineConfig(skip_types=("button",)), ["block", "button", "pad"])
    f = {k: i for i, k in enumerate(SHAPE_FIELDS)}
    assert abs(parts.table) < 0.001
    assert parts.shapes[0, f["top"]] == pytest.approx(0.045, abs=0.001)      # a top-down camera sees the tops
    assert parts.shapes[1, f["top"]] == pytest.approx(0.033, abs=0.001)      # skipped, yet measured
    assert np.isnan(parts.extents[1]).all() and (parts.centres[1] == located[1]).all()
    assert parts.shapes[0, f["x_hi"]] - parts.shapes[0, f["x_lo"]] == pytest.approx(0.04, abs=0.008)
    assert parts.shapes[0, f["shift"]] == pytest.approx(np.hypot(0.006, 0.004), abs=0.003)
    assert parts.shapes[2, f["above_table"]] == 1 and parts.shapes[0, f["above_table"]] == 0
    nothing = refine_parts(points, colours, np.stack([reference((30, 200, 30))]), located[:1])
    assert np.isnan(nothing.shapes).all() and np.isnan(nothing.extents).all()
