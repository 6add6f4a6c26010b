"""The Drake tabletop world: a Panda, a table and the objects of a `SceneSpec`, with cameras.

Physics (measured, see docs/sim_benchmark.md and shared notes/panda.md): a discrete
MultibodyPlant, 10 ms steps, the SAP solver and hydroelastic contact with point-contact fallback;
movable objects compliant hydroelastic (modulus 3e5 Pa: 1e6 made a light broom unstable at steps
above 7 ms), table, fixtures and the Panda's hand and fingers rigid; particles point contact. The arm is
driven by Drake's PD-controlled joint actuators (gains from notes/panda.md) tracking a commanded
joint trajectory, plus gravity compensation (`InverseDynamics` on a Panda-only plant) as
feed-forward. `panda_finger_joint2` mimics joint 1 through SAP's coupler constraint.

Truth (`snapshot`, `object_pose`, `link_pose`, `particle_bodies`, the cameras' instance masks) is
what a real robot does not have. `seal()` makes those accessors raise `TruthSealed` except inside
`privileged(use)`, one of `PRIVILEGED_USES`: the parts outside the system (building, the expert,
the oracle, disturbances, the scorer) declare each read, and `privileged_uses` counts them.
A sealed world's observations carry no masks.

Names used in `WorldSnapshot.contacts`: object names, "table" and "gripper" (hand and fingers).
Fixtures are welded to the table and reported in contact with it. Other robot links and particles
are not reported.
"""
from __future__ import annotations

from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    PerceptionProperties,
    ProximityProperties,
    RenderLabel,
    Rgba,
    Role,
    RoleAssign,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamics
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import MatrixGain
from pydrake.trajectories import PiecewisePolynomial

from sim import objects as lib
from sim.assets import PANDA_ARM_JOINTS, PANDA_FINGER_JOINTS, panda_urdf
from sim.cameras import CameraConfig, CameraRig, Observation
from sim.scene import GRIPPER_MAX, SceneSpec
from sim.snapshot import ObjectState, WorldSnapshot

KP = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0, 400.0, 400.0)
KD = (50.0, 50.0, 50.0, 50.0, 20.0, 20.0, 10.0, 20.0, 20.0)
EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0, 20.0, 20.0)
GRIPPER_BODIES = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
EE_FRAME = "panda_grasptarget"

PRIVILEGED_USES = ("build", "prefix", "disturbance", "scorer", "oracle", "expert", "record")
"""What may read a sealed world's truth: building and settling a scene, `policy.evaluate`'s expert
prefix, a disturbance from outside, the final scorer, the oracle grounder, the motion-planning
expert, and recordings made for people (a storyboard, a video)."""


class TruthSealed(Exception):
    """Simulator truth read from a sealed world outside `World.privileged` (a learned part cheated).
    Not a RuntimeError, so that no handler of failed actions takes it for one."""


@dataclass(frozen=True)
class PhysicsConfig:
    time_step: float = 0.01
    contact_model: str = "hydroelastic_with_fallback"  # or "point"
    discrete_contact_approximation: str = "sap"
    contact: lib.ContactParams = lib.ContactParams()
    gravity_compensation: bool = True

    def __post_init__(self):
        if not 1e-4 <= self.time_step <= 0.02:
            raise ValueError(f"physics.time_step must be in [1e-4, 0.02] s, got {self.time_step}")
        if self.contact_model not in ("hydroelastic_with_fallback", "point", "hydroelastic"):
            raise ValueError(f"physics.contact_model: unknown {self.contact_model!r}")
        if self.discrete_contact_approximation not in ("sap", "similar", "lagged"):
            raise ValueError("physics.discrete_contact_approximation must be a SAP-family solver "
                             "(sap, similar, lagged): the finger coupler needs it")


@dataclass(frozen=True)
class WorldConfig:
    physics: PhysicsConfig = PhysicsConfig()
    cameras: CameraConfig | None = CameraConfig()  # None: no rendering
    panda_visual: str = "collision"                 # or "full": the heavy visual meshes (sim.assets)
    cache_dir: str | None = None                    # Panda model cache (default ~/.cache/tampil)


class _Command:
    """Desired arm trajectory q(t) (7) and gripper opening w(t) (1), in simulation time."""

    def __init__(self, arm: PiecewisePolynomial, gripper: PiecewisePolynomial):
        self.arm, self.gripper = arm, gripper
        self.darm, self.dgripper = arm.MakeDerivative(), gripper.MakeDerivative()

    @classmethod
    def hold(cls, q, width) -> "_Command":
        return cls(PiecewisePolynomial(np.asarray(q, float).reshape(7, 1)),
                   PiecewisePolynomial(np.array([[float(width)]])))

    def desired_state(self, t: float) -> np.ndarray:
        w = float(self.gripper.value(t)[0, 0]) / 2
        dw = float(self.dgripper.value(t)[0, 0]) / 2
        q = self.arm.value(t)[:, 0]
        v = self.darm.value(t)[:, 0]
        return np.concatenate([q, [w, w], v, [dw, dw]])


class JointCommandSource(LeafSystem):
    """Outputs the desired [q; v] of the 9 actuated Panda joints from the command in its state."""

    def __init__(self):
        super().__init__()
        self.set_name("joint_command")
        self._index = self.DeclareAbstractState(AbstractValue.Make(_Command.hold(np.zeros(7), GRIPPER_MAX)))
        self.DeclareVectorOutputPort("desired_state", BasicVector(18), self._calc)

    def _calc(self, context, output):
        cmd = context.get_abstract_state(self._index).get_value()
        output.SetFromVector(cmd.desired_state(context.get_time()))

    def get(self, context) -> _Command:
        return context.get_abstract_state(self._index).get_value()

    def set(self, context, command: _Command) -> None:
        context.get_mutable_abstract_state(self._index).set_value(command)


@dataclass
class _Handles:
    plant: MultibodyPlant
    scene_graph: object
    diagram: object
    panda: object
    command: JointCommandSource
    objects: dict[str, lib.AddedObject]
    particles: list[object]                         # particle bodies
    body_names: dict[int, str]                      # body index -> snapshot name
    finger_index: tuple[int, int]
    corners: dict[str, dict[str, np.ndarray]]
    cameras: CameraRig | None
    instances: tuple[str, ...]
    visualizer: object | None = None
    control_plant: MultibodyPlant | None = None


class World:
    """The simulated tabletop. `reset(scene)` builds it; `step`, commands, `snapshot`, `observe`.

    Typical use::

        world = World(random_scene(0))
        world.move_to(q, duration=2.0, gripper=0.08)   # advances the simulation
        snap = world.snapshot(); obs = world.observe()
    """

    def __init__(self, scene: SceneSpec, config: WorldConfig = WorldConfig(), meshcat=None):
        self.config = config
        self._meshcat = meshcat
        cache = Path(config.cache_dir) if config.cache_dir else None
        self._urdf = panda_urdf(cache, config.panda_visual)
        self._mesh_dir = cache / "meshes" if cache else None
        self.scene: SceneSpec | None = None
        self.sealed = False
        self.privileged_uses: Counter[str] = Counter()
        self._privileged: list[str] = []
        self.reset(scene)

    # --- truth -------------------------------------------------------------------------------
    def seal(self) -> None:
        """From now on, truth is read only inside `privileged(use)` (see the module doc)."""
        self.sealed = True

    @contextmanager
    def privileged(self, use: str):
        """Allow truth reads for `use` (one of PRIVILEGED_USES) within the block, and count it."""
        if use not in PRIVILEGED_USES:
            raise ValueError(f"unknown privileged use {use!r}; uses: {', '.join(PRIVILEGED_USES)}")
        self.privileged_uses[use] += 1
        self._privileged.append(use)
        try:
            yield self
        finally:
            self._privileged.pop()

    def _truth(self, what: str) -> None:
        if self.sealed and not self._privileged:
            raise TruthSealed(f"{what}: simulator truth read from a sealed world outside World.privileged()")

    # --- building ----------------------------------------------------------------------------
    def reset(self, scene: SceneSpec | None = None) -> None:
        """Rebuild for a new scene (or restore the current scene's initial state)."""
        if scene is not None and scene != self.scene:
            self.scene = scene
            self._h = self._build(scene)
            self.simulator = Simulator(self._h.diagram)
            self.simulator.set_target_realtime_rate(0.0)
        self.context = self.simulator.get_mutable_context()
        self.context.SetTime(0.0)
        self._h.diagram.SetDefaultContext(self.context)
        self._set_initial_state(self.scene)
        self.simulator.Initialize()

    def _build(self, scene: SceneSpec) -> _Handles:
        phys = self.config.physics
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(
            time_step=phys.time_step, contact_model=phys.contact_model,
            discrete_contact_approximation=phys.discrete_contact_approximation), builder)
        hydro = phys.contact_model != "point"
        th = scene.table_height
        panda = Parser(plant).AddModels(str(self._urdf))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", panda), RigidTransform([0, 0, th]))
        for name, effort, kp, kd in zip(PANDA_ARM_JOINTS + PANDA_FINGER_JOINTS, EFFORT, KP, KD):
            act = plant.AddJointActuator(name, plant.GetJointByName(name, panda), effort)
            act.set_controller_gains(PdControllerGains(p=kp, d=kd))

        # Labels: 1..n objects in scene order, then table, robot, particle.
        instances = scene.names + ("table", "robot", "particle")
        label = {n: RenderLabel(i + 1) for i, n in enumerate(instances)}
        contact = phys.contact
        table = lib.add_object(plant, "table", lib.table_model(), kind="table", color=lib.TABLE_COLOR,
                               X_WB=RigidTransform([0, 0, th]), welded=True, label=label["table"],
                               contact=contact, hydroelastic=hydro, friction=contact.table_friction,
                               mesh_dir=self._mesh_dir)
        objs: dict[str, lib.AddedObject] = {}
        particles = []
        for spec in scene.objects:
            info = spec.kind_info
            X_WB = _base_pose(spec, th)
            objs[spec.name] = lib.add_object(plant, spec.name, spec.model(), kind=spec.kind, color=spec.rgba,
                                             X_WB=X_WB, welded=not info.movable, label=label[spec.name],
                                             contact=contact, hydroelastic=hydro, mesh_dir=self._mesh_dir)
            if spec.joint is not None:
                objs[spec.name].joint.set_default_positions([spec.model().articulation.denormalise(spec.joint)])
            for k, p_B in enumerate(_particle_slots(spec.model(), spec.particles)):
                added = lib.add_object(plant, f"{spec.name}_particle{k}", lib.particle_model(), kind="particle",
                                       color=lib.PARTICLE_COLOR, X_WB=X_WB @ RigidTransform(p_B), welded=False,
                                       label=label["particle"], contact=contact, hydroelastic=False,
                                       friction=lib.PARTICLE_FRICTION)
                particles.append(added.bodies["body"])
        self._configure_panda_geometry(plant, scene_graph, panda, contact, hydro, label["robot"])
        plant.Finalize()

        body_names = {table.bodies["body"].index(): "table"}
        for name, added in objs.items():
            for body in added.bodies.values():
                body_names[body.index()] = name
        for b in GRIPPER_BODIES:
            body_names[plant.GetBodyByName(b, panda).index()] = "gripper"
        fingers = (plant.GetBodyByName("panda_leftfinger", panda).index(),
                   plant.GetBodyByName("panda_rightfinger", panda).index())

        control = None  # the gravity-compensation plant: InverseDynamics needs it kept alive
        command = builder.AddSystem(JointCommandSource())
        builder.Connect(command.get_output_port(), plant.get_desired_state_input_port(panda))
        if phys.gravity_compensation:
            control = MultibodyPlant(0.0)
            Parser(control).AddModels(str(self._urdf))
            control.WeldFrames(control.world_frame(), control.GetFrameByName("panda_link0"), RigidTransform([0, 0, th]))
            for name in PANDA_ARM_JOINTS + PANDA_FINGER_JOINTS:
                control.AddJointActuator(name, control.GetJointByName(name))
            control.Finalize()
            gravity = builder.AddSystem(InverseDynamics(control, InverseDynamics.InverseDynamicsMode.kGravityCompensation))
            gravity.set_name("gravity_compensation")
            to_actuation = builder.AddSystem(MatrixGain(control.MakeActuationMatrix().T))
            builder.Connect(plant.get_state_output_port(panda), gravity.get_input_port_estimated_state())
            builder.Connect(gravity.get_output_port_generalized_force(), to_actuation.get_input_port())
            builder.Connect(to_actuation.get_output_port(), plant.get_actuation_input_port(panda))
        else:
            from pydrake.systems.primitives import ConstantVectorSource
            zero = builder.AddSystem(ConstantVectorSource(np.zeros(9)))
            builder.Connect(zero.get_output_port(), plant.get_actuation_input_port(panda))

        rig = None
        if self.config.cameras is not None:
            rig = CameraRig.add_to(builder, plant, scene_graph, self.config.cameras)
            rig.set_labels(len(instances))
        visualizer = None
        if self._meshcat is not None:
            from sim.viewer import add_visualizer
            visualizer = add_visualizer(builder, scene_graph, self._meshcat)
        diagram = builder.Build()
        corners = {n: a.model.link_corners() for n, a in objs.items()}
        return _Handles(plant, scene_graph, diagram, panda, command, objs, particles, body_names, fingers,
                        corners, rig, instances, visualizer, control)

    @staticmethod
    def _configure_panda_geometry(plant, scene_graph, panda, contact: lib.ContactParams, hydro: bool,
                                  robot_label: RenderLabel) -> None:
        """Friction + rigid hydroelastic hand and fingers, no self-collision, one render label."""
        inspector = scene_graph.model_inspector()
        source = plant.get_source_id()
        ids = []
        for index in plant.GetBodyIndices(panda):
            body = plant.get_body(index)
            for gid in plant.GetCollisionGeometriesForBody(body):
                props = ProximityProperties()
                mu = contact.friction
                lib.AddContactMaterial(contact.dissipation, contact.point_stiffness, CoulombFriction(mu, mu), props)
                if hydro and body.name() in GRIPPER_BODIES:
                    lib.AddRigidHydroelasticProperties(0.01, props)
                relax = contact.relaxation_time if contact.relaxation_time is not None else plant.time_step()
                props.AddProperty("material", "relaxation_time", relax)
                scene_graph.AssignRole(source, gid, props, RoleAssign.kReplace)
                ids.append(gid)
            for gid in plant.GetVisualGeometriesForBody(body):
                old = inspector.GetPerceptionProperties(gid)
                if old is None:
                    continue
                perception = PerceptionProperties(old)
                perception.UpdateProperty("label", "id", robot_label)
                if body.name() in GRIPPER_BODIES:
                    perception.UpdateProperty("phong", "diffuse", Rgba(0.35, 0.35, 0.38, 1.0))
                scene_graph.RemoveRole(source, gid, Role.kPerception)  # kReplace refuses perception
                scene_graph.AssignRole(source, gid, perception, RoleAssign.kNew)
        scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ids)))

    def _set_initial_state(self, scene: SceneSpec) -> None:
        h = self._h
        ctx = self.plant_context
        q = np.concatenate([scene.robot_q, [scene.gripper / 2] * 2])
        h.plant.SetPositions(ctx, h.panda, q)
        h.plant.SetVelocities(ctx, h.panda, np.zeros(9))
        h.command.set(h.command.GetMyContextFromRoot(self.context), _Command.hold(scene.robot_q, scene.gripper))

    # --- accessors ---------------------------------------------------------------------------
    @property
    def plant(self) -> MultibodyPlant:
        return self._h.plant

    @property
    def diagram(self):
        return self._h.diagram

    @property
    def scene_graph(self):
        return self._h.scene_graph

    @property
    def panda(self):
        return self._h.panda

    @property
    def plant_context(self):
        return self._h.plant.GetMyMutableContextFromRoot(self.simulator.get_mutable_context())

    @property
    def time(self) -> float:
        return self.context.get_time()

    @property
    def cameras(self) -> CameraRig | None:
        return self._h.cameras

    @property
    def particle_bodies(self) -> list:
        """The RigidBody of every particle (scene order of their starting containers); truth."""
        self._truth("particle_bodies")
        return list(self._h.particles)

    @property
    def visualizer(self):
        """The MeshcatVisualizer when built with `meshcat`, else None."""
        return self._h.visualizer

    @property
    def meshcat(self):
        return self._meshcat

    @property
    def urdf(self) -> Path:
        return self._urdf

    def q(self) -> np.ndarray:
        """Arm joint angles (7,)."""
        return self.plant.GetPositions(self.plant_context, self.panda)[:7].copy()

    def gripper_opening(self) -> float:
        return float(np.sum(self.plant.GetPositions(self.plant_context, self.panda)[7:9]))

    def ee_pose(self) -> RigidTransform:
        """Forward kinematics: world pose of the grasp frame (0.105 m along panda_hand z)."""
        return self.plant.GetFrameByName(EE_FRAME, self.panda).CalcPoseInWorld(self.plant_context)

    def object_pose(self, name: str) -> RigidTransform:
        """World pose of the object's base frame (bottom centre); truth."""
        self._truth(f"object_pose({name!r})")
        added = self._h.objects[name]
        return self.plant.EvalBodyPoseInWorld(self.plant_context, added.bodies[added.model.links[0].name])

    def link_pose(self, name: str, link: str) -> RigidTransform:
        """World pose of link `link` of object `name` (e.g. a tap's "lever", a drawer's "drawer"); truth."""
        self._truth(f"link_pose({name!r}, {link!r})")
        added = self._h.objects[name]
        if link not in added.bodies:
            raise KeyError(f"object {name!r} has no link {link!r}; links: {', '.join(added.bodies)}")
        return self.plant.EvalBodyPoseInWorld(self.plant_context, added.bodies[link])

    # --- commands and time -------------------------------------------------------------------
    @property
    def commanded(self) -> tuple[np.ndarray, float]:
        """(arm q, gripper opening) the controller tracks now."""
        cmd = self._h.command.get(self._h.command.GetMyContextFromRoot(self.context))
        return cmd.arm.value(self.time)[:, 0].copy(), float(cmd.gripper.value(self.time)[0, 0])

    def set_arm_command(self, q=None, gripper: float | None = None) -> None:
        """Hold the arm at `q` (7,) and the gripper at opening `gripper` (m); None keeps the current."""
        q_now, w_now = self.commanded
        q = q_now if q is None else _check_q(q)
        w = w_now if gripper is None else _check_gripper(gripper)
        self._h.command.set(self._h.command.GetMyContextFromRoot(self.context), _Command.hold(q, w))

    def follow(self, times, qs, gripper: float | None = None) -> None:
        """Track a joint path: `qs` (N, 7) reached at `times` (N,) seconds from now, joined by a
        shape-preserving cubic with zero end velocities. Does not advance time."""
        q_now, w_now = self.commanded
        t0 = self.time
        rel = np.asarray(times, float).reshape(-1)
        if len(rel) == 0 or rel[0] <= 0 or np.any(np.diff(rel) <= 0):
            raise ValueError(f"follow(): times must be positive and increasing, got {rel}")
        if len(rel) != len(np.asarray(qs, float).reshape(-1, 7)):
            raise ValueError(f"follow(): {len(rel)} times for {len(np.asarray(qs).reshape(-1, 7))} configurations")
        times = np.concatenate([[t0], t0 + rel])
        qs = np.vstack([q_now, np.asarray(qs, float).reshape(-1, 7)])
        arm = PiecewisePolynomial.CubicShapePreserving(times, qs.T, zero_end_point_derivatives=True)
        w = w_now if gripper is None else _check_gripper(gripper)
        grip = PiecewisePolynomial.FirstOrderHold([t0, t0 + min(0.5, times[-1] - t0)], np.array([[w_now, w]]))
        self._h.command.set(self._h.command.GetMyContextFromRoot(self.context), _Command(arm, grip))

    def move_to(self, q, duration: float = 2.0, gripper: float | None = None, settle: float = 0.0) -> None:
        """Move to `q` in `duration` s (and set the gripper), then advance `settle` s more."""
        self.follow([duration], [_check_q(q)], gripper)
        self.step(duration + settle)

    def set_gripper(self, opening: float, duration: float = 0.5) -> None:
        """Open/close the gripper (0 = fully closed: squeezes what is between the fingers)."""
        self.set_arm_command(None, opening)
        self.step(duration)

    def step(self, duration: float) -> None:
        if duration < 0:
            raise ValueError(f"duration must be >= 0, got {duration}")
        self.simulator.AdvanceTo(self.time + duration)

    def place_object(self, name: str, x: float, y: float, yaw: float) -> None:
        """Put a movable object's base (bottom centre) upright at (x, y) on the table with yaw
        `yaw`, at rest, carrying the particles inside it along: a disturbance from outside the
        robot (tests, the benchmark). Time does not advance."""
        self._truth(f"place_object({name!r})")
        if not self.scene.object(name).kind_info.movable:
            raise ValueError(f"place_object: {name} is a fixture (welded to the table)")
        from pydrake.multibody.math import SpatialVelocity
        plant, ctx = self.plant, self.plant_context
        added = self._h.objects[name]
        body = added.bodies[added.model.links[0].name]
        X_old = plant.EvalBodyPoseInWorld(ctx, body)
        # touching the table, as a scene starts: a gap of even 0.1 mm made the thin compliant lid
        # chatter and flip within a second at 10 ms steps (measured)
        X_new = RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, self.scene.table_height])
        interior = added.model.interior
        inside = []
        if interior is not None:
            X_LW = plant.EvalBodyPoseInWorld(ctx, added.bodies[interior.link]).inverse()
            for p in self._h.particles:
                p_L = X_LW @ plant.EvalBodyPoseInWorld(ctx, p).translation()
                if np.all(np.abs(p_L - interior.center) <= interior.half):
                    inside.append((p, X_old.inverse() @ plant.EvalBodyPoseInWorld(ctx, p)))
        for b, X in [(body, X_new)] + [(p, X_new @ X_OP) for p, X_OP in inside]:
            plant.SetFreeBodyPose(ctx, b, X)
            plant.SetFreeBodySpatialVelocity(ctx, b, SpatialVelocity.Zero())

    # --- state -------------------------------------------------------------------------------
    def snapshot(self) -> WorldSnapshot:
        """The symbolic-state view of the plant: poses, boxes, joints, particles, contacts; truth."""
        self._truth("snapshot()")
        h, plant, ctx = self._h, self._h.plant, self.plant_context
        particle_p = np.array([plant.EvalBodyPoseInWorld(ctx, b).translation() for b in h.particles]).reshape(-1, 3)
        states = {}
        for spec in self.scene.objects:
            added = h.objects[spec.name]
            base = added.bodies[added.model.links[0].name]
            X_WB = plant.EvalBodyPoseInWorld(ctx, base)
            X_BW = X_WB.inverse()
            pts = []
            for link, corners in h.corners[spec.name].items():
                X_BL = X_BW @ plant.EvalBodyPoseInWorld(ctx, added.bodies[link])
                pts.append(corners @ X_BL.rotation().matrix().T + X_BL.translation())
            pts = np.concatenate(pts)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            X_WO = X_WB @ RigidTransform((lo + hi) / 2)
            joint = None
            if added.joint is not None:
                joint = added.model.articulation.normalise(float(added.joint.GetOnePosition(ctx)))
            n = 0
            interior = added.model.interior
            if interior is not None and len(particle_p):
                X_LW = plant.EvalBodyPoseInWorld(ctx, added.bodies[interior.link]).inverse()
                p_L = particle_p @ X_LW.rotation().matrix().T + X_LW.translation()
                n = int(np.sum(np.all(np.abs(p_L - interior.center) <= interior.half, axis=1)))
            states[spec.name] = ObjectState(spec.name, spec.pddl_type, X_WO.GetAsMatrix4(), (hi - lo) / 2,
                                            joint, n, interior is not None)
        contacts, held = self._contacts()
        return WorldSnapshot(states, contacts, held, self.scene.table_height)

    def _contacts(self) -> tuple[frozenset, frozenset]:
        h = self._h
        results = h.plant.get_contact_results_output_port().Eval(self.plant_context)
        inspector = h.scene_graph.model_inspector()
        body_pairs = set()
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            body_pairs.add((int(info.bodyA_index()), int(info.bodyB_index())))
        for i in range(results.num_hydroelastic_contacts()):
            surface = results.hydroelastic_contact_info(i).contact_surface()
            a = h.plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_M())).index()
            b = h.plant.GetBodyFromFrameId(inspector.GetFrameId(surface.id_N())).index()
            body_pairs.add((int(a), int(b)))
        names = {int(k): v for k, v in h.body_names.items()}
        contacts = set()
        touching: dict[int, set[str]] = {int(f): set() for f in h.finger_index}
        for a, b in body_pairs:
            na, nb = names.get(a), names.get(b)
            for finger, other in ((a, nb), (b, na)):
                if finger in touching and other not in (None, "gripper"):
                    touching[finger].add(other)
            if na and nb and na != nb:
                contacts.add(frozenset((na, nb)))
        for spec in self.scene.objects:
            if not spec.kind_info.movable and spec.pose.z <= 1e-3:
                contacts.add(frozenset((spec.name, "table")))
        left, right = touching.values()     # held: an object of the scene between both fingers (not the table)
        return frozenset(contacts), frozenset((left & right) & {spec.name for spec in self.scene.objects})

    def observe(self) -> Observation:
        """Render every camera and read the robot's proprioception (a sealed world's: without masks)."""
        if self._h.cameras is None:
            raise RuntimeError("observe(): this world was built with cameras=None")
        plant, ctx = self.plant, self.plant_context
        v = plant.GetVelocities(ctx, self.panda)
        images = self._h.cameras.render(self.context, plant, masks=not self.sealed or bool(self._privileged))
        return Observation(images, self._h.instances, self.q(), v[:7].copy(),
                           self.gripper_opening(), self.ee_pose().GetAsMatrix4(), self.time)

    def instance_names(self) -> tuple[str, ...]:
        return self._h.instances


def _base_pose(spec, table_height: float) -> RigidTransform:
    p = spec.pose
    return RigidTransform(RollPitchYaw(0, 0, p.yaw), [p.x, p.y, table_height + p.z])


def _particle_slots(model: lib.ObjectModel, n: int) -> list[np.ndarray]:
    """n particle centres on a grid inside the container interior (base-link frame), bottom up."""
    if n == 0:
        return []
    it = model.interior
    r = lib.PARTICLE_RADIUS
    pitch = 2 * r + 0.002
    per_row = max(1, int((2 * it.half[0] - 2 * r) // pitch) + 1)
    zs = it.center[2] - it.half[2] + r + 0.002
    out = []
    for k in range(n):
        layer, idx = divmod(k, per_row * per_row)
        i, j = divmod(idx, per_row)
        off = (per_row - 1) * pitch / 2
        out.append(np.array([it.center[0] + i * pitch - off, it.center[1] + j * pitch - off, zs + layer * pitch]))
    return out


def _check_q(q) -> np.ndarray:
    q = np.asarray(q, float).reshape(-1)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"arm command must be 7 finite joint angles, got {q}")
    return q


def _check_gripper(w: float) -> float:
    w = float(w)
    if not 0.0 <= w <= GRIPPER_MAX:
        raise ValueError(f"gripper opening must be in [0, {GRIPPER_MAX}] m, got {w}")
    return w
