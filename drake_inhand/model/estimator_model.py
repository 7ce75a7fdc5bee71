"""The estimator's own model of hand and object: kinematics, Jacobians and signed distance.

It is built from an estimation setup (the same model files as the simulator) but never
shares the simulator's state: the hand is welded with its palm frame P at the origin of
this model's world (so W ≡ P here), and the
object is a free body placed at the *estimated* pose. One scratch context serves every query
of one model; ``with_own_scratch`` gives another user (another Drake context of the estimator)
its own scratch over the same immutable model.

Finger points and their Jacobians come from ``HandKinematics``, built from this plant. The
link–object distances come from ``convex_distance`` when every link and object shape is one
it supports (boxes, spheres, capsules, meshes as their hulls), and from SceneGraph otherwise;
a pair the compiled query cannot answer is asked of SceneGraph. Surface points (re-anchoring)
come from a second SceneGraph that holds the object alone, at rest in its frame O.
"""

from __future__ import annotations

import copy

import numpy as np
from pydrake.geometry import Box, CollisionFilterDeclaration, GeometrySet, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from drake_inhand.estimation.geometry import LinkObjectDistance, SurfacePoint
from drake_inhand.model import model_files as models
from drake_inhand.model.convex_distance import ShapeTable, convex_set
from drake_inhand.model.directives import (
    HAND,
    OBJECT,
    collision_bodies,
    hand_directives,
    hand_joints,
    object_directive,
)
from drake_inhand.model.hand_kinematics import HandKinematics
from drake_inhand.model.setup import EstimationSetup


def _apply(X: RigidTransform, p: np.ndarray) -> np.ndarray:
    """X·p with numpy: pydrake's RigidTransform @ point is slow through its wrapper, and one
    3×4 matrix crosses it faster than its rotation and translation apart."""
    X34 = X.GetAsMatrix34()
    return X34[:, :3] @ p + X34[:, 3]


def _joint_effort_limits(plant, hand, joints) -> np.ndarray:
    """(m,) per joint of ``joints``, the summed effort limits (N·m) of the hand's actuators
    that drive it (Drake lets a joint have several); inf for a joint without one."""
    efforts = {joint.index(): [] for joint in joints}
    for index in plant.GetJointActuatorIndices(hand):
        actuator = plant.get_joint_actuator(index)
        efforts.get(actuator.joint().index(), []).append(actuator.effort_limit())
    return np.array([sum(limits) if limits else np.inf for limits in efforts.values()])


class EstimatorModel:
    """Hand (welded, P at the origin) + free object in a plant with a SceneGraph.

    Parameters
    ----------
    setup : the hand and object model files, the palm body and gravity in P.
    compiled_distances : False: SceneGraph answers every distance query (the reference the
        compiled ones are tested against).
    """

    def __init__(self, setup: EstimationSetup, compiled_distances: bool = True):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        plant.mutable_gravity_field().set_gravity_vector(np.asarray(setup.gravity_P, dtype=float))
        parser = Parser(plant)
        models.configure_parser(parser)
        ProcessModelDirectives(hand_directives(
            setup.hand_model, setup.palm_body, setup.object_model, setup.object_body,
            RigidTransform(), RigidTransform()), parser)
        plant.Finalize()
        self._diagram = builder.Build()
        self._plant = plant
        self._scene_graph = scene_graph
        hand = plant.GetModelInstanceByName(HAND)
        joints = hand_joints(plant, hand)
        self.joint_names = [joint.name() for joint in joints]
        self._hand = hand
        self.joint_damping = np.array([joint.default_damping() for joint in joints])
        # What the model lets each measured joint do, for the filter's plausibility check of
        # readings: its speed (the larger of |lower| and |upper| velocity limit, rad/s) and
        # the effort limit of the actuators that drive it (N·m); inf where the model has none.
        self.joint_velocity_limits = np.array([
            max(abs(joint.velocity_lower_limits()[0]), abs(joint.velocity_upper_limits()[0]))
            for joint in joints])
        self.joint_effort_limits = _joint_effort_limits(plant, hand, joints)
        self._object_body = plant.GetBodyByName(setup.object_body,
                                                plant.GetModelInstanceByName(OBJECT))
        links = collision_bodies(plant, scene_graph, hand)
        self.link_names = [body.name() for body in links]
        # Links welded to the palm put no torque on any joint: contacts there are invisible.
        welded = {body.index() for body in plant.GetBodiesWeldedTo(
            plant.GetBodyByName(setup.palm_body, hand))}
        self.link_is_felt = [body.index() not in welded for body in links]
        weights = [plant.get_body(index) for index in plant.GetBodyIndices(hand)]
        self._kinematics = HandKinematics(plant, joints, links, setup.hand_model, weights)
        self._g_P = np.array(plant.gravity_field().gravity_vector())
        inspector = scene_graph.model_inspector()
        self._geometry_link = {}
        for i, body in enumerate(links):
            for geometry in plant.GetCollisionGeometriesForBody(body):
                self._geometry_link[geometry] = i
        self._object_geometries = set(plant.GetCollisionGeometriesForBody(self._object_body))
        self._object_geometry_order = sorted(self._object_geometries, key=lambda g: g.get_value())
        self._X_BG = {g: inspector.GetPoseInFrame(g)
                      for g in list(self._geometry_link) + list(self._object_geometries)}
        # The same poses as numpy (R, p): the distance query converts witness points per pair.
        self._R_BG = {g: (X.rotation().matrix(), X.translation()) for g, X in self._X_BG.items()}
        # Links whose only collision shape is a sphere (fingertips): centre in L and radius.
        self.link_spheres: dict[int, tuple[np.ndarray, float]] = {}
        for i, body in enumerate(links):
            geometries = plant.GetCollisionGeometriesForBody(body)
            shape = inspector.GetShape(geometries[0]) if len(geometries) == 1 else None
            if isinstance(shape, Sphere):
                self.link_spheres[i] = (self._X_BG[geometries[0]].translation().copy(),
                                        shape.radius())
        # Links whose only collision shape is a box: the box's axes in L (its columns), R_LG.
        self.link_boxes: dict[int, np.ndarray] = {}
        for i, body in enumerate(links):
            geometries = plant.GetCollisionGeometriesForBody(body)
            if len(geometries) == 1 and isinstance(inspector.GetShape(geometries[0]), Box):
                self.link_boxes[i] = self._R_BG[geometries[0]][0].copy()
        # Every face of a box is flat: where the object is made of boxes, a box link's edge
        # can lie on a face (``edge_alignment``).
        self.object_faces_flat = all(isinstance(inspector.GetShape(g), Box)
                                     for g in self._object_geometry_order)
        # ... and the outward normals of those faces, in O (F, 3), each once.
        normals = [sign * self._R_BG[g][0][:, a] for g in self._object_geometry_order
                   for a in range(3) for sign in (1.0, -1.0)] if self.object_faces_flat else []
        self.object_face_normals = np.unique(np.round(np.reshape(normals, (-1, 3)), 12), axis=0)
        self._query_port = scene_graph.get_query_output_port()
        self._link_geometries = [plant.GetCollisionGeometriesForBody(body) for body in links]
        self._reset_scratch()
        self._shapes = self._shape_table(inspector) if compiled_distances else None
        self._surface = _ObjectSurface(setup)
        if self._shapes is not None:
            # Compiled (or loaded from numba's cache) now, not inside the first step.
            self._nearest_arrays(np.zeros(len(links), dtype=bool), 0.0)

    def _reset_scratch(self) -> None:
        """A fresh scratch: the diagram context (with its collision filters), the joint
        angles and object pose of the queries, the poses cached for them, and the count of
        distance fallbacks. Nothing else of the model changes after construction."""
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = self._plant.GetMyMutableContextFromRoot(self._context)
        self._scene_graph_context = self._scene_graph.GetMyMutableContextFromRoot(self._context)
        # Only hand–object pairs matter; hand–hand pairs would cost time in every query.
        hand_geometries = GeometrySet(list(self._geometry_link))
        self._scene_graph.collision_filter_manager(self._scene_graph_context).Apply(
            CollisionFilterDeclaration().ExcludeWithin(hand_geometries))
        self._skipped = (frozenset(), None)  # links left out of distance queries, filter id
        m = self.num_joints
        self._q, self._X_PO, self._plant_synced = np.zeros(m), RigidTransform(), False
        self._R_PO, self._p_PO = np.eye(3), np.zeros(3)
        self._body_poses = None
        self._kinematics.set_positions(np.zeros(m))
        # Pairs the compiled query could not answer, asked of SceneGraph instead.
        self.distance_fallbacks = 0

    def with_own_scratch(self) -> EstimatorModel:
        """A model that answers exactly as this one and shares its immutable parts (plant,
        diagram, SceneGraph, shape tables, kinematic tables, the object's surface model), with
        scratch of its own (``_reset_scratch``): a query on one never changes the other.
        The estimator gives each of its Drake contexts one, at the cost of a context rather
        than of parsing the models."""
        clone = copy.copy(self)
        clone._kinematics = copy.copy(self._kinematics)
        clone._reset_scratch()
        return clone

    def _shape_table(self, inspector):
        """The compiled distance query's shapes and its (object, link) pairs, or None when a
        shape is one it does not support. Bodies: the links in order, then the object."""
        object_body = len(self._link_geometries)
        sets, pairs, pair_ids = [], [], []
        object_sets = []
        for g in self._object_geometry_order:
            object_sets.append(len(sets))
            sets.append(convex_set(inspector.GetShape(g), self._X_BG[g]))
        for link, geometries in enumerate(self._link_geometries):
            for g in geometries:
                for o, object_id in zip(object_sets, self._object_geometry_order, strict=True):
                    pairs.append((o, len(sets), object_body, link, link))
                    pair_ids.append((link, g, object_id))
                sets.append(convex_set(inspector.GetShape(g), self._X_BG[g]))
        if any(s is None for s in sets):
            return None
        pairs = np.array(pairs, dtype=np.int64).reshape(-1, 5)
        return ShapeTable(sets), pairs, pair_ids

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def object_shapes(self) -> list[tuple[object, RigidTransform]]:
        """The object's collision shapes with their poses X_OG in the object frame O."""
        inspector = self._scene_graph.model_inspector()
        return [(inspector.GetShape(g), self._X_BG[g]) for g in self._object_geometry_order]

    def set_configuration(self, q: np.ndarray, X_PO: RigidTransform | None = None) -> None:
        """Hand joint angles q (m,) in model joint order and, if given, the object pose X_PO."""
        self._q = np.array(q, dtype=float)
        self._kinematics.set_positions(self._q)
        self._body_poses = None
        self._plant_synced = False
        if X_PO is not None:
            self.set_object_pose(X_PO)

    def set_object_pose(self, X_PO: RigidTransform) -> None:
        """The object pose X_PO alone, the joint angles kept."""
        X34 = X_PO.GetAsMatrix34()
        self.place_object(X34[:, :3], X34[:, 3])

    def place_object(self, R_PO: np.ndarray, p_PO: np.ndarray) -> None:
        """The object pose as the filter keeps it, R_PO (3, 3) and p_PO (3,), which the model
        reads and never writes into: a RigidTransform each step would cost the filter time."""
        self._R_PO, self._p_PO, self._X_PO = R_PO, p_PO, None
        self._body_poses = None  # the links' and the object's, for the compiled query
        self._plant_synced = False

    def plant_context(self):
        """The plant's context at the current configuration. The compiled kinematics and
        distances do not need it, so it is brought up to date only when asked for: setting it
        through pydrake is a large share of a step (docs/performance.md)."""
        if not self._plant_synced:
            self._plant.SetPositions(self._plant_context, self._hand, self._q)
            if self._X_PO is None:
                self._X_PO = RigidTransform(RotationMatrix(self._R_PO), self._p_PO)
            self._plant.SetFreeBodyPose(self._plant_context, self._object_body, self._X_PO)
            self._plant_synced = True
        return self._plant_context

    def R_PL(self, link: int) -> np.ndarray:
        """(3, 3) orientation of a link's body frame L in P at the current configuration."""
        return self._kinematics.R_PL(link)

    def angular_jacobian(self, link: int) -> np.ndarray:
        """(3, m) the link's angular velocity Jacobian in P at the current configuration."""
        return self._kinematics.angular_jacobian(link)

    def finger_points(self, links: list[int], p_LC: np.ndarray):
        """Positions (n, 3) in P and stacked translational Jacobians (3n, m) of link points
        (``HandKinematics``).

        Parameters
        ----------
        links : n link indices; p_LC : (n, 3) the points in their link frames.
        """
        return self._kinematics.finger_points(links, p_LC)

    def gravity_torques(self) -> np.ndarray:
        """τ_g (m,) at the current configuration (Drake's sign: right-hand side of the dynamics)."""
        return self._kinematics.gravity_torques(self._g_P)

    def link_object_distances(self, max_distance: float, skip=frozenset()
                              ) -> list[LinkObjectDistance]:
        """Per hand link not in ``skip``, its closest approach to the object within
        ``max_distance`` (m)."""
        if self._shapes is not None:
            asked = np.ones(len(self.link_names), dtype=bool)
            asked[list(skip)] = False
            distance, p_PCo, p_PCf, n_P = self._nearest_arrays(asked, max_distance)
            R_PB, p_PB = self._body_poses
            results = []
            for link in np.flatnonzero(asked & (distance <= max_distance)).tolist():
                results.append(LinkObjectDistance(
                    link=link, distance=float(distance[link]), p_PCf=p_PCf[link],
                    p_LCf=R_PB[link].T @ (p_PCf[link] - p_PB[link]), p_PCo=p_PCo[link],
                    n_P=n_P[link]))
            return results
        self._skip_links(frozenset(skip))
        self.plant_context()
        query = self._query_port.Eval(self._scene_graph_context)
        best = {}  # link -> (distance, pair, object geometry is A)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance):
            object_is_A = pair.id_A in self._object_geometries
            link = self._geometry_link.get(pair.id_B if object_is_A else pair.id_A)
            if link is None or (link in best and best[link][0] <= pair.distance):
                continue
            best[link] = (pair.distance, pair, object_is_A)
        results = []
        for link in sorted(best):
            distance, pair, object_is_A = best[link]
            if object_is_A:
                object_id, link_id = pair.id_A, pair.id_B
                p_GCo, p_GCf, n_W = pair.p_ACa, pair.p_BCb, -pair.nhat_BA_W
            else:
                object_id, link_id = pair.id_B, pair.id_A
                p_GCo, p_GCf, n_W = pair.p_BCb, pair.p_ACa, pair.nhat_BA_W
            R_BG, p_BG = self._R_BG[link_id]
            p_BCf = R_BG @ p_GCf + p_BG
            X_PB = query.GetPoseInWorld(link_id)
            results.append(LinkObjectDistance(
                link=link, distance=distance, p_PCf=_apply(X_PB, p_GCf), p_LCf=p_BCf,
                p_PCo=_apply(query.GetPoseInWorld(object_id), p_GCo), n_P=np.asarray(n_W)))
        return results

    def link_gaps(self, links) -> list[SurfacePoint]:
        """Per link of ``links``, the object's surface point nearest to it (its closest
        geometry pair, at any distance), the outward normal there and the link's signed
        distance, in P. Links in contact are answered too: neither query here is subject to
        the collision filters."""
        if self._shapes is not None:
            distance, p_PN, n_P = self.link_gap_arrays(links)
            return [SurfacePoint(p_PN[k], n_P[k], d)
                    for k, d in enumerate(distance.tolist())]
        gaps = []
        for link in links:
            best = min((self._drake_pair(link_id, object_id)
                        for link_id in self._link_geometries[link]
                        for object_id in self._object_geometry_order), key=lambda pair: pair[0])
            gaps.append(SurfacePoint(best[1], best[3], best[0]))
        return gaps

    def link_gap_arrays(self, links) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``link_gaps`` as arrays: signed distances (k,), surface points p_PN (k, 3) and
        outward normals n_P (k, 3) of the k ``links``."""
        if self._shapes is None:
            gaps = self.link_gaps(links)
            return (np.array([g.distance for g in gaps]), np.array([g.p_PN for g in gaps]),
                    np.array([g.n_P for g in gaps]))
        asked = np.zeros(len(self.link_names), dtype=bool)
        asked[links] = True
        distance, p_PCo, _, n_P = self._nearest_arrays(asked, np.inf)
        return distance[links], p_PCo[links], n_P[links]

    def _nearest_arrays(self, asked: np.ndarray, max_distance: float):
        """Per link (asked, a mask over the links, or not), its nearest pair within
        ``max_distance``: distance (L,) (inf where none, or not asked), object witness
        p_PCo, link witness p_PCf and outward object normal n_P (L, 3), from the compiled
        query, or SceneGraph's where that failed."""
        table, pairs, pair_ids = self._shapes
        if self._body_poses is None:
            R_PL, p_PL = self._kinematics.link_poses()
            self._body_poses = (np.concatenate([R_PL, self._R_PO[None]]),
                                np.concatenate([p_PL, self._p_PO[None]]))
        distance, a_P, b_P, n_P, failed = table.nearest(pairs, asked, *self._body_poses,
                                                        max_distance)
        if failed.any():
            for k in np.flatnonzero(failed).tolist():
                self.distance_fallbacks += 1
                link, link_id, object_id = pair_ids[k]
                pair = self._drake_pair(link_id, object_id)
                if pair[0] <= max_distance and pair[0] < distance[link]:
                    distance[link] = pair[0]
                    a_P[link], b_P[link], n_P[link] = pair[1], pair[2], pair[3]
        return distance, a_P, b_P, n_P

    def _drake_pair(self, link_id, object_id):
        """SceneGraph's closest points of one link geometry and one object geometry:
        (distance, object witness, link witness, outward object normal), in P."""
        self.plant_context()
        query = self._query_port.Eval(self._scene_graph_context)
        pair = query.ComputeSignedDistancePairClosestPoints(link_id, object_id)
        # SceneGraph orders the pair by id, whatever the order asked for.
        if pair.id_A == link_id:
            p_GCf, p_GCo, n_P = pair.p_ACa, pair.p_BCb, np.asarray(pair.nhat_BA_W)
        else:
            p_GCf, p_GCo, n_P = pair.p_BCb, pair.p_ACa, -np.asarray(pair.nhat_BA_W)
        return (pair.distance, _apply(query.GetPoseInWorld(object_id), p_GCo),
                _apply(query.GetPoseInWorld(link_id), p_GCf), n_P)

    def _skip_links(self, skip: frozenset) -> None:
        """Filters the skipped links' pairs with the object out of the query itself: near
        pairs cost a GJK/EPA each, and the skipped ones (links already in contact) are most
        of them. The set changes only when contacts come or go."""
        if skip == self._skipped[0]:
            return
        manager = self._scene_graph.collision_filter_manager(self._scene_graph_context)
        if self._skipped[1] is not None:
            manager.RemoveDeclaration(self._skipped[1])
        filter_id = None
        if skip:
            links = GeometrySet([g for link in skip for g in self._link_geometries[link]])
            filter_id = manager.ApplyTransient(CollisionFilterDeclaration().ExcludeBetween(
                links, GeometrySet(list(self._object_geometries))))
        self._skipped = (skip, filter_id)

    def nearest_surface_point(self, p_PQ: np.ndarray, threshold: float = 0.05):
        """The object's surface point nearest to Q (SurfacePoint), or None if none is within
        ``threshold`` (m). Point queries use the true (non-convex) object surface."""
        R_PO, p_PO = self._R_PO, self._p_PO
        surface = self._surface.nearest(R_PO.T @ (np.asarray(p_PQ, dtype=float) - p_PO),
                                        threshold)
        if surface is None:
            return None
        return SurfacePoint(R_PO @ surface.p_PN + p_PO, R_PO @ surface.n_P, surface.distance)


class _ObjectSurface:
    """The object alone, at rest in its own frame O, for point queries: a re-anchoring asks
    one point, and the hand's model would first update every link's pose (pydrake), then
    measure the point against the links too. Here a query costs the point's distance to the
    object's geometries only, less than half the time (docs/performance.md)."""

    def __init__(self, setup: EstimationSetup):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        parser = Parser(plant)
        models.configure_parser(parser)
        # Loaded as the hand's model loads it, its body frame O at the world's origin.
        ProcessModelDirectives(ModelDirectives(
            directives=[object_directive(setup.object_model, setup.object_body,
                                         RigidTransform())]), parser)
        plant.Finalize()
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self._query = scene_graph.get_query_output_port().Eval(
            scene_graph.GetMyContextFromRoot(self._context))
        body = plant.GetBodyByName(setup.object_body, plant.GetModelInstanceByName(OBJECT))
        self._X_OG = {g: self._query.GetPoseInWorld(g).GetAsMatrix34()
                      for g in plant.GetCollisionGeometriesForBody(body)}

    def nearest(self, p_OQ: np.ndarray, threshold: float) -> SurfacePoint | None:
        """``EstimatorModel.nearest_surface_point`` in O: point, normal and distance."""
        surface, best = None, np.inf
        for result in self._query.ComputeSignedDistanceToPoint(p_OQ, threshold):
            if result.id_G in self._X_OG and abs(result.distance) < best:
                best = abs(result.distance)
                gradient = np.asarray(result.grad_W)
                X_OG = self._X_OG[result.id_G]
                surface = SurfacePoint(X_OG[:, :3] @ result.p_GN + X_OG[:, 3],
                                       gradient / np.linalg.norm(gradient), result.distance)
        return surface
