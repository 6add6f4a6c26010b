"""grounding.grounder.unseen: the objects whose colour part the refinement did not find."""
import numpy as np

from grounding.grounder import unseen
from grounding.refine import SHAPE_FIELDS, Parts, RefineConfig


def test_an_object_is_unseen_where_no_part_was_accepted_and_a_kind_left_as_located_where_none_was_measured():
    n = 4
    extents = np.full((n, 2, 2), np.nan)
    shapes = np.full((n, len(SHAPE_FIELDS)), np.nan)
    extents[0] = shapes[0, 0] = 0.1              # a block refined to its part: seen
    shapes[1, 0] = 0.1                           # a block whose part was measured but refused: unseen
    shapes[2, 0] = 0.1                           # a drawer (left as located) whose part was measured: seen
    parts = Parts(np.zeros((n, 3)), extents, shapes, 0.0)   # the fourth, a tap with nothing measured: unseen
    names, types = ["block1", "block2", "drawer1", "tap1"], ["block", "block", "drawer", "tap"]
    assert unseen(parts, names, types, RefineConfig()) == {"block2", "tap1"}
