"""The estimator's own model of hand and object: kinematics, Jacobians and signed distance.

It is built from the same scenario as the simulator but never shares its state: the hand is
welded with its palm frame P at the origin of this model's world (so W ≡ P here), and the
object is a free body placed at the *estimated* pose. One scratch context serves every query.

Finger points and their Jacobians come from ``HandKinematics``, built from this plant.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from drake_inhand import models
from drake_inhand.hand_kinematics import HandKinematics
from drake_inhand.scenario import Scenario
from drake_inhand.simulation import HAND, OBJECT, collision_bodies, hand_directives, hand_joints


def _apply(X: RigidTransform, p: np.ndarray) -> np.ndarray:
    """X·p with numpy: pydrake's RigidTransform @ point costs ~10 µs through its wrapper, and
    one 3×4 matrix crosses it faster than its rotation and translation apart."""
    X34 = X.GetAsMatrix34()
    return X34[:, :3] @ p + X34[:, 3]


@dc.dataclass(frozen=True)
class LinkObjectDistance:
    """Closest points between one hand link and the object (all in P unless named)."""

    link: int  # index into EstimatorModel.link_names
    distance: float  # m, negative when penetrating
    p_PCf: np.ndarray  # (3,) witness point on the link
    p_LCf: np.ndarray  # (3,) the same point in the link's body frame L
    p_PCo: np.ndarray  # (3,) witness point on the object
    n_P: np.ndarray  # (3,) outward unit normal of the object at the contact


@dc.dataclass(frozen=True)
class SurfacePoint:
    """The nearest point N of the object's surface to a query point, in P."""

    p_PN: np.ndarray  # (3,)
    n_P: np.ndarray  # (3,) outward unit normal (signed-distance gradient)
    distance: float  # m, signed distance of the query point


class EstimatorModel:
    """Hand (welded, P at the origin) + free object in a plant with a SceneGraph.

    Parameters
    ----------
    scenario : the hand and object models and the hand's place in the world (for gravity).
    """

    def __init__(self, scenario: Scenario):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        R_WP = scenario.hand.X_WP.GetDeterministicValue().rotation().matrix()
        plant.mutable_gravity_field().set_gravity_vector(R_WP.T @ np.asarray(scenario.gravity_W))
        parser = Parser(plant)
        models.configure_parser(parser)
        ProcessModelDirectives(
            hand_directives(scenario, RigidTransform(), RigidTransform()), parser)
        plant.Finalize()
        self._diagram = builder.Build()
        self._plant = plant
        self._scene_graph = scene_graph
        hand = plant.GetModelInstanceByName(HAND)
        joints = hand_joints(plant, hand)
        self.joint_names = [joint.name() for joint in joints]
        self._hand = hand
        self._v_indices = np.array([joint.velocity_start() for joint in joints])
        self.joint_damping = np.array([joint.default_damping() for joint in joints])
        self._object_body = plant.GetBodyByName(scenario.object.body,
                                                plant.GetModelInstanceByName(OBJECT))
        links = collision_bodies(plant, scene_graph, hand)
        self.link_names = [body.name() for body in links]
        # Links welded to the palm put no torque on any joint: contacts there are invisible.
        welded = {body.index() for body in plant.GetBodiesWeldedTo(
            plant.GetBodyByName(scenario.hand.palm_body, hand))}
        self.link_is_felt = [body.index() not in welded for body in links]
        self._kinematics = HandKinematics(plant, joints, links, scenario.hand.model)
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
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = plant.GetMyMutableContextFromRoot(self._context)
        scene_graph_context = scene_graph.GetMyMutableContextFromRoot(self._context)
        # Only hand–object pairs matter; hand–hand pairs would cost time in every query.
        hand_geometries = GeometrySet(list(self._geometry_link))
        scene_graph.collision_filter_manager(scene_graph_context).Apply(
            CollisionFilterDeclaration().ExcludeWithin(hand_geometries))
        self._query_port = scene_graph.get_query_output_port()
        self._scene_graph_context = scene_graph_context
        self._link_geometries = [plant.GetCollisionGeometriesForBody(body) for body in links]
        self._skipped = (frozenset(), None)  # links left out of distance queries, filter id

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def object_shapes(self) -> list[tuple[object, RigidTransform]]:
        """The object's collision shapes with their poses X_OG in the object frame O."""
        inspector = self._scene_graph.model_inspector()
        return [(inspector.GetShape(g), self._X_BG[g]) for g in self._object_geometry_order]

    def set_configuration(self, q: np.ndarray, X_PO: RigidTransform) -> None:
        """Hand joint angles q (m,) in model joint order and the object pose X_PO."""
        self._plant.SetPositions(self._plant_context, self._hand, q)
        self._kinematics.set_positions(q)
        self.set_object_pose(X_PO)

    def set_object_pose(self, X_PO: RigidTransform) -> None:
        """The object pose X_PO alone, the joint angles kept."""
        self._plant.SetFreeBodyPose(self._plant_context, self._object_body, X_PO)

    def R_PL(self, link: int) -> np.ndarray:
        """(3, 3) orientation of a link's body frame L in P at the current configuration."""
        return self._kinematics.R_PL(link)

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
        tau = self._plant.CalcGravityGeneralizedForces(self._plant_context)
        return tau[self._v_indices]

    def link_object_distances(self, max_distance: float, skip=frozenset()
                              ) -> list[LinkObjectDistance]:
        """Per hand link not in ``skip``, its closest approach to the object within
        ``max_distance`` (m)."""
        self._skip_links(frozenset(skip))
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

    def link_gap(self, link: int) -> SurfacePoint:
        """The object's surface point nearest to one link (its closest geometry pair, at any
        distance), the outward normal there and the link's signed distance, in P. A pair
        query is not subject to the collision filters, so links in contact are answered."""
        query = self._query_port.Eval(self._scene_graph_context)
        best = None
        for link_id in self._link_geometries[link]:
            for object_id in self._object_geometry_order:
                pair = query.ComputeSignedDistancePairClosestPoints(link_id, object_id)
                if best is None or pair.distance < best.distance:
                    best = pair
        return SurfacePoint(_apply(query.GetPoseInWorld(best.id_B), best.p_BCb),
                            np.asarray(best.nhat_BA_W), best.distance)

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
        query = self._query_port.Eval(self._scene_graph_context)
        surface, best = None, np.inf
        for result in query.ComputeSignedDistanceToPoint(p_PQ, threshold):
            if result.id_G in self._object_geometries and abs(result.distance) < best:
                best = abs(result.distance)
                gradient = np.asarray(result.grad_W)
                surface = SurfacePoint(_apply(query.GetPoseInWorld(result.id_G), result.p_GN),
                                       gradient / np.linalg.norm(gradient), result.distance)
        return surface
