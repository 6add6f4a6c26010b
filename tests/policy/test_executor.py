"""Closed-loop execution by a keypoint policy, with scripted policies (no learning needed)."""
import numpy as np
import pytest

from planner import Action, Atom
from policy.executor import EXPERT_KEYPOINTS, ExecutorConfig, KeypointPolicy, PolicyExecutor, Prediction, linear_move
from sim.cameras import CameraConfig
from sim.keypoint import Keypoint, matrix_to_quaternion
from sim.predicates import true_atoms
from sim.scene import ObjectSpec, Pose, SceneSpec
from common.outcome import KEYPOINT_BUDGET
from sim.tasks import settled_world


class Scripted:
    """Plays a fixed list of keypoints, then says done."""

    needs_observation = True

    def __init__(self, keypoints):
        self.keypoints = keypoints
        self.seen = []

    def predict(self, observation, action, references, step):
        self.seen.append((observation is not None, sorted(references), step))
        if step >= len(self.keypoints):
            return Prediction(self.keypoints[-1], 1.0)
        return Prediction(self.keypoints[step], 0.0)


def _world():
    return settled_world(SceneSpec((ObjectSpec("block", "block1", Pose(0.5, 0.05, 0.0, 0.3)),
                                    ObjectSpec("block", "block2", Pose(0.45, -0.2)))),
                         cameras=CameraConfig(width=32, height=32))


def _top_down_pick(world, name):
    from sim.kinematics import PandaKinematics
    o = world.snapshot().objects[name]
    yaw = float(np.arctan2(o.pose[1, 0], o.pose[0, 0]))
    R = PandaKinematics(world.urdf, world.scene.table_height).top_down(yaw).matrix()
    q = matrix_to_quaternion(R)
    grasp = o.position + [0, 0, o.half_extents[2] - 0.025]
    return [Keypoint(grasp + [0, 0, 0.12], q, True), Keypoint(grasp, q, True), Keypoint(grasp, q, False),
            Keypoint(grasp + [0, 0, 0.15], q, False)]


def test_a_scripted_policy_completes_a_pick_in_physics():
    world = _world()
    policy = Scripted(_top_down_pick(world, "block1"))
    refs = {"block1": np.zeros((8, 8, 3), np.uint8), "block2": np.ones((8, 8, 3), np.uint8)}
    outcome = PolicyExecutor(policy).execute(world, Action("pick", "block1"), references=refs)
    assert outcome.completed and outcome.keypoints == 4 and outcome.sim_seconds > 1.0
    assert Atom("holding", "block1") in true_atoms(world.snapshot())
    assert policy.seen[0] == (True, ["block1", "block2"], 0)   # observed, every object's reference (the whole scene)
    assert isinstance(policy, KeypointPolicy)


def test_a_policy_that_needs_kinds_is_given_the_problems_types():
    world = _world()

    class Typed(Scripted):
        needs_types = True

        def predict(self, observation, action, references, step, types=None):
            self.types = types
            return super().predict(observation, action, references, step)
    policy = Typed(_top_down_pick(world, "block1")[:1])
    PolicyExecutor(policy).execute(world, Action("pick", "block1"))
    assert policy.types == {"block1": "block", "block2": "block"}


def test_an_unreachable_keypoint_is_a_failure_with_its_cause():
    world = _world()
    far = _top_down_pick(world, "block1")[:1]
    far = [Keypoint(np.array([1.6, 0.0, 0.3]), far[0].quaternion, True)]
    outcome = PolicyExecutor(Scripted(far)).execute(world, Action("pick", "block1"))
    assert not outcome.completed and outcome.cause == "ik_infeasible" and "keypoint 0" in outcome.message


def test_a_policy_that_never_says_done_stops_at_the_budget():
    world = _world()

    class Hover:
        needs_observation = False

        def predict(self, observation, action, references, step):
            X = world.ee_pose().GetAsMatrix4()
            X[2, 3] += 0.02 if step % 2 else -0.02
            return Prediction(Keypoint.from_matrix(X, True), 0.0)

    executor = PolicyExecutor(Hover(), ExecutorConfig(budget_factor=2.0))
    outcome = executor.execute(world, Action("push", "block1"))
    assert not outcome.completed and outcome.cause == KEYPOINT_BUDGET
    assert outcome.keypoints == 2 * EXPERT_KEYPOINTS["push"] == executor.budget(Action("push", "block1"))


@pytest.mark.parametrize("task", ["stack_blocks", "turn_tap", "pour_from_cup_to_cup", "sweep_to_dustpan",
                                  "open_drawer", "pick_and_lift", "push_buttons", "slide_block_to_target",
                                  "close_jar", "meat_off_grill", "stack_wine"])
def test_budget_table_covers_the_experts_keypoints(task):
    from collections import Counter

    from sim.expert import Expert
    from sim.tasks import get_task, plan_for
    t = get_task(task)
    scene = t.scene(1000)
    world = settled_world(scene)
    plan = plan_for(t, scene, world.snapshot())
    trace = Expert(world, seed=1000, record=False).execute(plan)
    for a, n in Counter(trace.keypoint_actions).items():
        assert n <= EXPERT_KEYPOINTS[plan[a].name], (plan[a], n)
    # the executor moves as the expert did: transit or straight line, keypoint by keypoint
    step = [trace.keypoint_actions[:i].count(a) for i, a in enumerate(trace.keypoint_actions)]
    types = [linear_move(plan[a].name, k) for a, k in zip(trace.keypoint_actions, step)]
    assert types == trace.keypoint_linear, [(str(plan[a]), k) for a, k in zip(trace.keypoint_actions, step)]


def test_looking_again_on_the_way_corrects_a_far_prediction():
    """A policy that is 3 cm off from afar and exact from near: with `refine` the executor stops 70%
    of the way to a far keypoint (gripper unchanged), asks again for the same step, and goes where
    the nearer look says; near keypoints (the gripper closing in place) are not looked at twice."""
    world = _world()
    truth = _top_down_pick(world, "block1")

    class Sharper:
        needs_observation = False

        def __init__(self):
            self.asked = []

        def predict(self, observation, action, references, step):
            here = world.ee_pose().translation()
            self.asked.append((step, here.copy(), world.gripper_opening()))
            if step >= len(truth):
                return Prediction(truth[-1], 1.0)
            k = truth[step]
            off = np.array([0.0, 0.03, 0.0]) if np.linalg.norm(k.position - here) > 0.08 else 0.0
            return Prediction(Keypoint(k.position + off, k.quaternion, k.gripper_open), 0.0)

    policy = Sharper()
    start = world.ee_pose().translation()
    outcome = PolicyExecutor(policy, ExecutorConfig(look_again=1, look_again_actions=["pick"])).execute(world, Action("pick", "block1"))
    assert outcome.completed and outcome.keypoints == 4
    assert Atom("holding", "block1") in true_atoms(world.snapshot())
    steps = [s for s, _, _ in policy.asked]
    assert steps[:2] == [0, 0] and steps.count(2) == 1         # step 0 asked twice, the in-place close once
    step, there, opening = policy.asked[1]
    aimed = truth[0].position + [0, 0.03, 0]
    assert np.linalg.norm(there - (start + 0.7 * (aimed - start))) < 0.01 and opening > 0.03
    with pytest.raises(ValueError, match="look_again"):
        ExecutorConfig(look_again=-1)
    with pytest.raises(ValueError, match="look_again_actions"):
        ExecutorConfig(look_again_actions="lift")
    # by default only lift and slide-on look again; None: every action; refine 0: none
    default, every, never = (PolicyExecutor(policy, ExecutorConfig(**kw)) for kw in
                             ({}, {"look_again_actions": None}, {"look_again": 0, "look_again_actions": None}))
    assert default.looks_again("lift") and default.looks_again("slide-on")
    assert not default.looks_again("pick") and not default.looks_again("put-in")
    assert every.looks_again("pick") and not never.looks_again("lift")


def _spy_moves(monkeypatch):
    from sim.motion import MotionPlanner
    moves = []
    real = MotionPlanner.move_to_keypoint

    def spy(self, keypoint, linear=None, samples=0, on_sample=None):
        moves.append((keypoint, self.world.ee_pose().translation().copy()))
        return real(self, keypoint, linear=linear, samples=samples, on_sample=on_sample)

    monkeypatch.setattr(MotionPlanner, "move_to_keypoint", spy)
    return moves


def test_grip_in_place_closes_where_the_hand_is_not_where_the_policy_says(monkeypatch):
    """The closing keypoint predicted 2 cm beside the grasp: with `grip_in_place` only the fingers
    move (the hand stays where the descent left it) and the pick completes; without it the hand
    moves the 2 cm first."""
    truth = _top_down_pick(_world(), "block1")
    off = list(truth)
    off[2] = Keypoint(truth[2].position + [0.0, 0.02, 0.0], truth[2].quaternion, False)
    moves = _spy_moves(monkeypatch)
    world = _world()
    outcome = PolicyExecutor(Scripted(off), ExecutorConfig(grip_in_place=True)).execute(world, Action("pick", "block1"))
    assert outcome.completed and Atom("holding", "block1") in true_atoms(world.snapshot())
    close, hand = moves[2]
    assert not close.gripper_open and np.linalg.norm(close.position - hand) < 1e-6
    moves.clear()
    PolicyExecutor(Scripted(off), ExecutorConfig(grip_in_place=False)).execute(_world(), Action("pick", "block1"))
    close, hand = moves[2]
    assert np.linalg.norm(close.position - hand) > 0.015


class MissesOnce:
    """A pick whose first descent goes `offset` from the grasp (12 cm beside the block: it closes on
    nothing); from the second start on, the truth."""

    needs_observation = False

    def __init__(self, truth, offset=(0.0, 0.12, 0.0)):
        self.truth = truth
        self.offset = np.asarray(offset)
        self.starts = 0

    def predict(self, observation, action, references, step):
        if step == 0:
            self.starts += 1
        if step >= len(self.truth):
            return Prediction(self.truth[-1], 1.0)
        kp = self.truth[step]
        if self.starts == 1 and step in (1, 2):
            kp = Keypoint(kp.position + self.offset, kp.quaternion, kp.gripper_open)
        return Prediction(kp, 0.0)


def test_regrasp_undoes_a_closing_on_nothing_and_starts_the_action_over():
    truth = _top_down_pick(_world(), "block1")
    world = _world()
    policy = MissesOnce(truth)
    outcome = PolicyExecutor(policy, ExecutorConfig(regrasp=1)).execute(world, Action("pick", "block1"))
    assert outcome.completed and Atom("holding", "block1") in true_atoms(world.snapshot())
    assert policy.starts == 2 and outcome.keypoints == 8          # 3 + the retreat + 4, the budget
    world = _world()
    outcome = PolicyExecutor(MissesOnce(truth), ExecutorConfig(regrasp=0)).execute(world, Action("pick", "block1"))
    assert Atom("holding", "block1") not in true_atoms(world.snapshot())   # without it: lifted nothing
    with pytest.raises(ValueError, match="regrasp"):
        ExecutorConfig(regrasp=-1)


def test_regrasp_backs_off_a_descent_that_stopped_on_the_object_before_closing(monkeypatch):
    """The first descent aims 5 cm into the block: the fingers land on it and the hand stops short.
    With `regrasp` the hand does not close there; it backs off and starts over."""
    truth = _top_down_pick(_world(), "block1")
    moves = _spy_moves(monkeypatch)
    world = _world()
    policy = MissesOnce(truth, offset=(0.0, 0.0, -0.05))
    outcome = PolicyExecutor(policy, ExecutorConfig(regrasp=1)).execute(world, Action("pick", "block1"))
    assert outcome.completed and Atom("holding", "block1") in true_atoms(world.snapshot())
    assert policy.starts == 2
    assert all(kp.gripper_open for kp, _ in moves[:5])       # approach, descent, back off (open, up), approach


def test_a_first_keypoint_that_closes_the_hand_moves_there_and_is_no_grasp(monkeypatch):
    """As the expert's push: the fist closes on the way to the first keypoint. The hand goes there
    (not gripping in place) and the empty fist is not taken for a failed grasp."""
    truth = _top_down_pick(_world(), "block1")
    fist = [Keypoint(truth[0].position, truth[0].quaternion, False),
            Keypoint(truth[0].position - [0, 0, 0.03], truth[0].quaternion, False)]
    moves = _spy_moves(monkeypatch)
    world = _world()
    policy = MissesOnce(fist, offset=(0.0, 0.0, 0.0))
    outcome = PolicyExecutor(policy).execute(world, Action("push", "block1"))
    assert outcome.completed and outcome.keypoints == 2 and policy.starts == 1
    assert np.linalg.norm(world.ee_pose().translation() - fist[1].position) < 0.01
    assert np.linalg.norm(moves[0][0].position - fist[0].position) < 1e-9 and not moves[0][0].gripper_open


def test_one_change_keeps_a_grasp_through_a_lift_predicted_open():
    """After the closing, a lift predicted with the hand open: by default the hand keeps the block
    (an action changes the gripper at most once after its first keypoint); without, it drops it."""
    truth = _top_down_pick(_world(), "block1")
    wrong = truth[:3] + [Keypoint(truth[3].position, truth[3].quaternion, True)]
    world = _world()
    assert PolicyExecutor(Scripted(wrong)).execute(world, Action("pick", "block1")).completed
    assert Atom("holding", "block1") in true_atoms(world.snapshot())
    world = _world()
    PolicyExecutor(Scripted(wrong), ExecutorConfig(one_change=False)).execute(world, Action("pick", "block1"))
    assert Atom("holding", "block1") not in true_atoms(world.snapshot())


def _fist_slide(world, finger_yaw):
    """A fist behind block1, down, pushed 16 cm along +x, lifted: the fingers along `finger_yaw`."""
    from sim.kinematics import PandaKinematics
    q = matrix_to_quaternion(PandaKinematics(world.urdf, world.scene.table_height).top_down(finger_yaw, np.pi).matrix())
    o = world.snapshot().objects["block1"]
    low = world.scene.table_height + 0.02
    start, end = o.position[:2] - [o.half_extents[0] + 0.035, 0.0], o.position[:2] + [0.16, 0.0]
    return [Keypoint(np.array([*start, low + 0.1]), q, False), Keypoint(np.array([*start, low]), q, False),
            Keypoint(np.array([*end, low]), q, False), Keypoint(np.array([*end, low + 0.1]), q, False)]


def test_square_push_turns_an_empty_fist_across_its_push_first(monkeypatch):
    """A fist whose fingers are 40 degrees off square to its push: with `square_push` it turns in place
    behind the block, then pushes with its fingers' axis across the push; its approach, descent and
    lift are as predicted; without the option every keypoint is one move, as predicted."""
    from sim.keypoint import quaternion_to_matrix
    moves = _spy_moves(monkeypatch)
    world = _world()
    plan = _fist_slide(world, np.pi / 2 + np.radians(40))
    x0 = world.snapshot().objects["block1"].position[0]
    outcome = PolicyExecutor(Scripted(plan), ExecutorConfig(look_again=0)).execute(     # no look on the way
        world, Action("slide-on", "block1", "block2"))
    assert outcome.completed and len(moves) == 5               # approach, descend, turn in place, push, lift
    turn, push = moves[2][0], moves[3][0]
    assert np.linalg.norm(turn.position - moves[2][1]) < 1e-9  # where the fist was
    assert np.allclose(turn.quaternion, push.quaternion) and np.allclose(push.position, plan[2].position)
    fingers = quaternion_to_matrix(push.quaternion)[:, 1]
    assert abs(fingers[0]) < 0.02 and abs(fingers[2]) < 1e-6   # across the push from where the fist is (+x), level
    assert np.allclose(moves[4][0].quaternion, plan[3].quaternion)  # the lift: vertical, as predicted
    assert world.snapshot().objects["block1"].position[0] > x0 + 0.08   # pushed
    moves.clear()
    PolicyExecutor(Scripted(plan), ExecutorConfig(square_push=False, look_again=0)).execute(
        _world(), Action("slide-on", "block1", "block2"))
    assert len(moves) == 4 and np.allclose(moves[2][0].quaternion, plan[2].quaternion)
    assert ExecutorConfig().square_push                          # on by default
    # slide-on looks again by default: 70% of the way with the fingers as predicted, then square to the end
    moves.clear()
    assert PolicyExecutor(Scripted(plan)).execute(_world(), Action("slide-on", "block1", "block2")).completed
    pushes = [k for k, _ in moves if abs(k.position[2] - plan[2].position[2]) < 0.01 and k.position[0] > plan[1].position[0] + 0.05]
    assert pushes[0].position[0] < plan[2].position[0] - 0.03 and np.allclose(pushes[-1].position, plan[2].position)
    assert abs(quaternion_to_matrix(pushes[0].quaternion)[0, 1]) > 0.5            # 40 degrees off, as predicted
    assert abs(quaternion_to_matrix(pushes[-1].quaternion)[0, 1]) < 0.05           # across what is left of the push
    with pytest.raises(ValueError, match="push_distance"):
        ExecutorConfig(push_distance=0.0)


class Verdicts:
    """A scripted effects monitor: says the action is undone `undone` times, then that it holds."""

    def __init__(self, undone: int):
        self.undone, self.asked = undone, []

    def holds(self, observation, action, objects, references):
        self.asked.append((observation is not None, str(action), objects["block2"], sorted(references)))
        return len(self.asked) > self.undone


def _nudges(world, n, gripper_open=True):
    X = world.ee_pose().GetAsMatrix4()
    q = matrix_to_quaternion(X[:3, :3])
    return [Keypoint(X[:3, 3] + [0.0, 0.0, -0.02 * (k + 1)], q, gripper_open) for k in range(n)]


def test_an_action_the_monitor_finds_undone_is_started_over_within_its_budget(monkeypatch):
    refs = {"block1": np.zeros((8, 8, 3), np.uint8), "block2": np.ones((8, 8, 3), np.uint8)}
    slide = Action("slide-on", "block1", "block2")            # the expert's 4 keypoints: a budget of 8
    world = _world()
    begin = world.ee_pose().translation().copy()
    moves = _spy_moves(monkeypatch)
    policy, monitor = Scripted(_nudges(world, 2)), Verdicts(undone=5)
    outcome = PolicyExecutor(policy, monitor=monitor).execute(world, slide, references=refs)
    assert outcome.completed and outcome.keypoints == 4       # two, found undone, started over: two more
    assert [s for _, _, s in policy.seen] == [0, 1, 2, 0, 1, 2]
    assert len(moves) == 5 and np.allclose(moves[2][0].position, begin)     # back where it began, then again
    assert moves[2][0].gripper_open and np.linalg.norm(moves[3][1] - begin) < 0.005
    # a fist (as a slide's) opens where it is first, letting go of whatever it caught, then goes back open
    moves.clear()
    world = _world()
    outcome = PolicyExecutor(Scripted(_nudges(world, 2, gripper_open=False)), monitor=Verdicts(undone=5)).execute(
        world, slide, references=refs)
    assert outcome.completed and outcome.keypoints == 4 and len(moves) == 6
    opening, back = moves[2][0], moves[3][0]
    assert opening.gripper_open and np.linalg.norm(opening.position - moves[2][1]) < 1e-9     # in place
    assert back.gripper_open and np.allclose(back.position, begin) and not moves[4][0].gripper_open
    assert monitor.asked == [(True, "(slide-on block1 block2)", "block", ["block1", "block2"])]   # once: retries=1
    # a monitor that finds it done, no retries, an action not retried, or no room for a whole attempt: no restart
    for config, nudges, action, asked in ((ExecutorConfig(), 2, slide, 1), (ExecutorConfig(retries=0), 2, slide, 0),
                                          (ExecutorConfig(), 2, Action("push", "block1"), 0),
                                          (ExecutorConfig(), 5, slide, 0)):
        world = _world()
        monitor = Verdicts(undone=0 if asked else 5)
        outcome = PolicyExecutor(Scripted(_nudges(world, nudges)), config, monitor=monitor).execute(world, action)
        assert outcome.completed and outcome.keypoints == nudges and len(monitor.asked) == asked
    assert not PolicyExecutor(Scripted([])).tries_again("slide-on")                       # no monitor: never
    assert PolicyExecutor(Scripted([]), ExecutorConfig(retry_actions=None), monitor=Verdicts(0)).tries_again("pick")
    with pytest.raises(ValueError, match="retries"):
        ExecutorConfig(retries=-1)
    with pytest.raises(ValueError, match="retry_actions"):
        ExecutorConfig(retry_actions="slide-on")
