//! A small rapier3d world shared by every task: the project's physics conventions in one place.
//!
//! Conventions (PyBullet-style tasks, REFERENCE.md section 2):
//! - **z is up, x is forward**, y is sideways; planar robots move in the x-z plane and hinge
//!   about the y axis.
//! - Gravity 9.8 m/s² along -z; a ground half-space at z = 0 with friction 0.8.
//! - One control step is [`CONTROL_DT`] = 0.0165 s, simulated as [`SUBSTEPS`] = 4 physics steps.
//! - Bodies get density 1000 ([`DEFAULT_DENSITY`]) unless told otherwise.
//! - Joints are rapier *impulse* joints (about 2.4x faster than multibody joints for a
//!   hopper-like chain, REFERENCE.md section 3). Jointed bodies never collide with each other.
//! - Robot parts collide with the ground only, unless [`World::set_self_collision`] is turned on
//!   before they are added.
//!
//! Building a robot: every body is created with the identity rotation at its build position, so
//! anchors and axes are given in **world coordinates at build time** and converted to local
//! frames here. Rebuild the whole [`World`] on every `reset` (it takes microseconds): a fresh world
//! carries no solver warm-start state over from the last episode, which keeps episodes
//! bit-identical for a given seed.
//!
//! A control step then reads:
//! ```ignore
//! for (joint, a) in joints.iter().zip(action) {
//!     world.apply_joint_effort(joint, gear * a); // N m for hinges, N for sliders
//! }
//! world.step_substeps(SUBSTEPS); // efforts act during all substeps, then are cleared
//! let q = world.joint_position(&joints[0]);
//! ```

use crate::env::Primitive;
use rapier3d::prelude::*;

/// Seconds of simulated time per control step.
pub const CONTROL_DT: f32 = 0.0165;
/// Physics steps per control step.
pub const SUBSTEPS: usize = 4;
/// Seconds per physics step.
pub const PHYSICS_DT: f32 = CONTROL_DT / SUBSTEPS as f32;
/// Gravitational acceleration (m/s², pointing along -z).
pub const GRAVITY: f32 = 9.8;
/// Friction coefficient of the ground.
pub const GROUND_FRICTION: f32 = 0.8;
/// Density (kg/m³) of a part whose model gives no mass.
pub const DEFAULT_DENSITY: f32 = 1000.0;

const GROUND_GROUP: Group = Group::GROUP_1;
const ROBOT_GROUP: Group = Group::GROUP_2;

/// A rigid body and its (first) collider.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Part {
    pub body: RigidBodyHandle,
    pub collider: ColliderHandle,
}

/// The degree of freedom a [`Joint`] leaves free.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// A hinge: position in radians, effort in N m.
    Revolute,
    /// A slider: position in metres, effort in N.
    Prismatic,
}

/// A one-degree-of-freedom joint between a parent and a child body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Joint {
    pub handle: ImpulseJointHandle,
    pub kind: JointKind,
    pub parent: RigidBodyHandle,
    pub child: RigidBodyHandle,
    /// `[low, high]` of the joint position, or `None` for an unlimited joint.
    pub limits: Option<[f32; 2]>,
    /// Anchor in the parent's and the child's frame, free axis in the parent's frame.
    local_anchor1: Vector,
    local_anchor2: Vector,
    local_axis1: Vector,
    /// Rotations of the joint frames in the parent's and the child's frame (x = free axis).
    frame1: Rotation,
    frame2: Rotation,
}

/// The rapier sets, pipeline and parameters of one scene, plus the ground.
pub struct World {
    /// All of rapier's state; public so a task can reach bodies and colliders directly.
    pub physics: PhysicsWorld,
    /// The ground half-space collider (z = 0, normal +z).
    pub ground: ColliderHandle,
    self_collision: bool,
}

impl Default for World {
    fn default() -> Self {
        Self::new()
    }
}

impl World {
    /// An empty scene: gravity, the physics step of [`PHYSICS_DT`], and the ground.
    pub fn new() -> Self {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        physics.integration_parameters.dt = PHYSICS_DT;
        let ground_body = physics.bodies.insert(RigidBodyBuilder::fixed());
        let ground_collider = ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z))
            .friction(GROUND_FRICTION)
            .collision_groups(InteractionGroups::new(GROUND_GROUP, Group::ALL, InteractionTestMode::And))
            .build();
        let ground = physics.colliders.insert_with_parent(ground_collider, ground_body, &mut physics.bodies);
        Self { physics, ground, self_collision: false }
    }

    /// Whether parts added from now on collide with each other (bodies joined directly by a
    /// joint never do). Off by default: parts collide with the ground only.
    pub fn set_self_collision(&mut self, enabled: bool) {
        self.self_collision = enabled;
    }

    /// A body that never moves, without a collider, to anchor a joint to the world (a rail, a
    /// pivot). It is a dynamic body with every axis locked rather than a fixed one: rapier 0.36
    /// solves a joint to a fixed body on a slower path (the cart-pole stepped 2.4x faster this way,
    /// BENCHMARKS.md).
    pub fn add_anchor(&mut self, position: Vector) -> RigidBodyHandle {
        let anchor = RigidBodyBuilder::dynamic().translation(position).locked_axes(LockedAxes::all());
        self.physics.bodies.insert(anchor.can_sleep(false))
    }

    /// A dynamic capsule from `a` to `b` (world coordinates) with the given radius and density.
    /// The body's origin is the segment's midpoint.
    pub fn add_capsule(&mut self, a: Vector, b: Vector, radius: f32, density: f32) -> Part {
        let center = (a + b) * 0.5;
        let body = self.add_dynamic_body(center);
        let collider = self.attach_capsule(body, a, b, radius, density);
        Part { body, collider }
    }

    /// A dynamic body without colliders at `center` (identity rotation); it never sleeps, so
    /// an applied effort always acts.
    pub fn add_dynamic_body(&mut self, center: Vector) -> RigidBodyHandle {
        self.physics.bodies.insert(RigidBodyBuilder::dynamic().translation(center).can_sleep(false))
    }

    /// A dynamic sphere.
    pub fn add_sphere(&mut self, center: Vector, radius: f32, density: f32) -> Part {
        let body = self.add_dynamic_body(center);
        let collider = self.attach(body, ColliderBuilder::ball(radius), Pose::IDENTITY, density);
        Part { body, collider }
    }

    /// A dynamic axis-aligned box (half extents in metres).
    pub fn add_box(&mut self, center: Vector, half_extents: Vector, density: f32) -> Part {
        let body = self.add_dynamic_body(center);
        let shape = ColliderBuilder::cuboid(half_extents.x, half_extents.y, half_extents.z);
        let collider = self.attach(body, shape, Pose::IDENTITY, density);
        Part { body, collider }
    }

    /// Adds one more capsule collider to an existing body (a head on a torso); `a`, `b` are in
    /// world coordinates at the body's current pose. The body's mass grows accordingly.
    pub fn attach_capsule(
        &mut self,
        body: RigidBodyHandle,
        a: Vector,
        b: Vector,
        radius: f32,
        density: f32,
    ) -> ColliderHandle {
        let to_local = self.physics.bodies[body].position().inverse();
        let shape = ColliderBuilder::capsule_from_endpoints(
            to_local.transform_point(a),
            to_local.transform_point(b),
            radius,
        );
        self.attach(body, shape, Pose::IDENTITY, density)
    }

    /// Adds any rapier collider to a body, with its pose relative to the body, in the robot's
    /// collision group (for shapes the helpers above do not cover, e.g. from an MJCF file).
    pub fn attach(
        &mut self,
        body: RigidBodyHandle,
        shape: ColliderBuilder,
        local_pose: Pose,
        density: f32,
    ) -> ColliderHandle {
        let filter = if self.self_collision { Group::ALL } else { GROUND_GROUP };
        let collider = shape
            .position(local_pose)
            .density(density)
            .friction(GROUND_FRICTION)
            .collision_groups(InteractionGroups::new(ROBOT_GROUP, filter, InteractionTestMode::And))
            .build();
        self.physics.colliders.insert_with_parent(collider, body, &mut self.physics.bodies)
    }

    /// Restricts a body to the x-z plane: no motion along y, rotation about y only (the planar
    /// root of Hopper, Walker2D and HalfCheetah). Apply it to every part of a planar robot.
    pub fn lock_to_xz_plane(&mut self, body: RigidBodyHandle) {
        let locked =
            LockedAxes::TRANSLATION_LOCKED_Y | LockedAxes::ROTATION_LOCKED_X | LockedAxes::ROTATION_LOCKED_Z;
        self.physics.bodies[body].set_locked_axes(locked, true);
    }

    /// A hinge between `parent` and `child` at `anchor` about `axis` (world coordinates at build
    /// time). The angle is 0 in the build pose and grows as the child turns positively about
    /// `axis` relative to the parent; `limits` are `[low, high]` in radians.
    pub fn add_revolute(
        &mut self,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
        anchor: Vector,
        axis: Vector,
        limits: Option<[f32; 2]>,
    ) -> Joint {
        self.add_joint(JointKind::Revolute, parent, child, anchor, axis, limits)
    }

    /// A slider between `parent` and `child` along `axis` through `anchor` (world coordinates at
    /// build time). The position is 0 in the build pose; `limits` are `[low, high]` in metres.
    pub fn add_prismatic(
        &mut self,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
        anchor: Vector,
        axis: Vector,
        limits: Option<[f32; 2]>,
    ) -> Joint {
        self.add_joint(JointKind::Prismatic, parent, child, anchor, axis, limits)
    }

    fn add_joint(
        &mut self,
        kind: JointKind,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
        anchor: Vector,
        axis: Vector,
        limits: Option<[f32; 2]>,
    ) -> Joint {
        let axis = axis.normalize();
        let pose1 = *self.physics.bodies[parent].position();
        let pose2 = *self.physics.bodies[child].position();
        let (locked, free) = match kind {
            JointKind::Revolute => (JointAxesMask::LOCKED_REVOLUTE_AXES, JointAxis::AngX),
            JointKind::Prismatic => (JointAxesMask::LOCKED_PRISMATIC_AXES, JointAxis::LinX),
        };
        let local_anchor1 = pose1.inverse().transform_point(anchor);
        let local_anchor2 = pose2.inverse().transform_point(anchor);
        let local_axis1 = pose1.rotation.inverse() * axis;
        let mut builder = GenericJointBuilder::new(locked)
            .local_anchor1(local_anchor1)
            .local_anchor2(local_anchor2)
            .local_axis1(local_axis1)
            .local_axis2(pose2.rotation.inverse() * axis)
            .contacts_enabled(false);
        if let Some(range) = limits {
            builder = builder.limits(free, range);
        }
        let handle = self.physics.impulse_joints.insert(parent, child, builder.build(), true);
        let (frame1, frame2) = match self.physics.impulse_joints.get(handle) {
            Some(j) => (j.data.local_frame1.rotation, j.data.local_frame2.rotation),
            None => (Rotation::IDENTITY, Rotation::IDENTITY),
        };
        Joint {
            handle,
            kind,
            parent,
            child,
            limits,
            local_anchor1,
            local_anchor2,
            local_axis1,
            frame1,
            frame2,
        }
    }

    /// Wraps a 1-DOF impulse joint that something else inserted (the MJCF loader) so the helpers
    /// below work on it; `None` unless it is a hinge or a slider (free axis: its frame's x).
    pub fn adopt_joint(
        &self,
        handle: ImpulseJointHandle,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
    ) -> Option<Joint> {
        let data = &self.physics.impulse_joints.get(handle)?.data;
        let (kind, free) = if data.locked_axes == JointAxesMask::LOCKED_REVOLUTE_AXES {
            (JointKind::Revolute, JointAxis::AngX)
        } else if data.locked_axes == JointAxesMask::LOCKED_PRISMATIC_AXES {
            (JointKind::Prismatic, JointAxis::LinX)
        } else {
            return None;
        };
        let (frame1, frame2) = (data.local_frame1, data.local_frame2);
        Some(Joint {
            handle,
            kind,
            parent,
            child,
            limits: data.limits(free).map(|l| [l.min, l.max]),
            local_anchor1: frame1.translation,
            local_anchor2: frame2.translation,
            local_axis1: frame1.rotation * Vector::X,
            frame1: frame1.rotation,
            frame2: frame2.rotation,
        })
    }

    /// The joint's position: radians for a hinge (in `[-pi, pi]`), metres for a slider.
    pub fn joint_position(&self, joint: &Joint) -> f32 {
        let pose1 = self.physics.bodies[joint.parent].position();
        let pose2 = self.physics.bodies[joint.child].position();
        match joint.kind {
            JointKind::Revolute => {
                let frame1 = pose1.rotation * joint.frame1;
                let frame2 = pose2.rotation * joint.frame2;
                let relative = frame1.inverse() * frame2;
                // The free axis is the joint frame's x axis: relative = (sin(q/2) x, cos(q/2)), up
                // to the quaternion's sign. atan2 keeps full precision near +-pi, where asin
                // (rapier's `RevoluteJoint::angle`) loses about 1e-3 rad in f32.
                let (x, w) =
                    if relative.w < 0.0 { (-relative.x, -relative.w) } else { (relative.x, relative.w) };
                2.0 * x.atan2(w)
            }
            JointKind::Prismatic => {
                let anchor1 = pose1.transform_point(joint.local_anchor1);
                let anchor2 = pose2.transform_point(joint.local_anchor2);
                (anchor2 - anchor1).dot(self.joint_axis(joint))
            }
        }
    }

    /// The joint's speed: rad/s for a hinge, m/s for a slider.
    pub fn joint_velocity(&self, joint: &Joint) -> f32 {
        let body1 = &self.physics.bodies[joint.parent];
        let body2 = &self.physics.bodies[joint.child];
        let axis = self.joint_axis(joint);
        match joint.kind {
            JointKind::Revolute => (body2.angvel() - body1.angvel()).dot(axis),
            JointKind::Prismatic => {
                let anchor1 = body1.position().transform_point(joint.local_anchor1);
                let anchor2 = body2.position().transform_point(joint.local_anchor2);
                (body2.velocity_at_point(anchor2) - body1.velocity_at_point(anchor1)).dot(axis)
            }
        }
    }

    /// The joint's free axis in world coordinates now (it turns with the parent).
    pub fn joint_axis(&self, joint: &Joint) -> Vector {
        *self.physics.bodies[joint.parent].rotation() * joint.local_axis1
    }

    /// Applies a torque (hinge, N m) or force (slider, N) along the joint's free axis: `+effort`
    /// on the child, `-effort` on the parent. It acts during the next [`World::step_substeps`]
    /// and is then cleared; several calls add up.
    pub fn apply_joint_effort(&mut self, joint: &Joint, effort: f32) {
        let axis = self.joint_axis(joint);
        match joint.kind {
            JointKind::Revolute => {
                self.physics.bodies[joint.child].add_torque(axis * effort, true);
                self.physics.bodies[joint.parent].add_torque(-axis * effort, true);
            }
            JointKind::Prismatic => {
                let (local1, local2) = (joint.local_anchor1, joint.local_anchor2);
                let child = &mut self.physics.bodies[joint.child];
                let anchor2 = child.position().transform_point(local2);
                child.add_force_at_point(axis * effort, anchor2, true);
                let parent = &mut self.physics.bodies[joint.parent];
                let anchor1 = parent.position().transform_point(local1);
                parent.add_force_at_point(-axis * effort, anchor1, true);
            }
        }
    }

    /// A passive spring-damper on the joint, pulling it toward `target` (the joint stiffness and
    /// damping of an MJCF model, e.g. HalfCheetah's). Solved implicitly by rapier's force-based
    /// motor, so stiff springs stay stable at the physics step.
    pub fn set_joint_spring(&mut self, joint: &Joint, target: f32, stiffness: f32, damping: f32) {
        let free = match joint.kind {
            JointKind::Revolute => JointAxis::AngX,
            JointKind::Prismatic => JointAxis::LinX,
        };
        if let Some(j) = self.physics.impulse_joints.get_mut(joint.handle, true) {
            j.data.set_motor_model(free, MotorModel::ForceBased);
            j.data.set_motor_position(free, target, stiffness, damping);
        }
    }

    /// Runs `n` physics steps, then clears all applied efforts and forces.
    pub fn step_substeps(&mut self, n: usize) {
        for _ in 0..n {
            self.physics.step();
        }
        for (_, body) in self.physics.bodies.iter_mut() {
            body.reset_forces(false);
            body.reset_torques(false);
        }
    }

    /// Whether two colliders touch now (an active contact point, after the last step).
    pub fn in_contact(&self, a: ColliderHandle, b: ColliderHandle) -> bool {
        self.physics.narrow_phase.contact_pair(a, b).is_some_and(|pair| pair.has_any_active_contact())
    }

    /// Whether a collider touches the ground now.
    pub fn touches_ground(&self, collider: ColliderHandle) -> bool {
        self.in_contact(collider, self.ground)
    }

    /// The body's state, for observations.
    pub fn body(&self, handle: RigidBodyHandle) -> &RigidBody {
        &self.physics.bodies[handle]
    }

    /// Mutable access to a body, e.g. to set an initial velocity on reset.
    pub fn body_mut(&mut self, handle: RigidBodyHandle) -> &mut RigidBody {
        &mut self.physics.bodies[handle]
    }

    /// Whether every dynamic body's pose and velocity are finite (a diverged simulation is not).
    pub fn is_finite(&self) -> bool {
        self.physics.bodies.iter().all(|(_, b)| {
            b.translation().is_finite()
                && b.rotation().is_finite()
                && b.linvel().is_finite()
                && b.angvel().is_finite()
        })
    }

    /// Every collider except the ground as a drawing primitive in world coordinates. Shapes
    /// other than capsules, spheres and boxes are drawn as their bounding box.
    pub fn primitives(&self) -> Vec<Primitive> {
        let mut out = Vec::new();
        for (handle, collider) in self.physics.colliders.iter() {
            if handle == self.ground || !collider.is_enabled() {
                continue;
            }
            // From the parent body's pose, which is current even before the first step after
            // a reset moved the bodies (collider poses only follow at the next step).
            let pose = match (collider.parent(), collider.position_wrt_parent()) {
                (Some(parent), Some(local)) => *self.physics.bodies[parent].position() * *local,
                _ => *collider.position(),
            };
            let pose = &pose;
            let shape = collider.shape();
            let primitive = if let Some(capsule) = shape.as_capsule() {
                Primitive::Capsule {
                    a: pose.transform_point(capsule.segment.a).to_array(),
                    b: pose.transform_point(capsule.segment.b).to_array(),
                    radius: capsule.radius,
                }
            } else if let Some(ball) = shape.as_ball() {
                Primitive::Sphere { center: pose.translation.to_array(), radius: ball.radius }
            } else if let Some(cuboid) = shape.as_cuboid() {
                Primitive::Cuboid {
                    center: pose.translation.to_array(),
                    half_extents: cuboid.half_extents.to_array(),
                    rotation: pose.rotation.to_array(),
                }
            } else {
                let aabb = shape.compute_local_aabb();
                Primitive::Cuboid {
                    center: pose.transform_point(aabb.center()).to_array(),
                    half_extents: aabb.half_extents().to_array(),
                    rotation: pose.rotation.to_array(),
                }
            };
            out.push(primitive);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ball_falls_and_rests_on_the_ground() {
        let mut world = World::new();
        let ball = world.add_sphere(Vector::new(0.0, 0.0, 1.0), 0.1, DEFAULT_DENSITY);
        for _ in 0..200 {
            world.step_substeps(SUBSTEPS);
        }
        let z = world.body(ball.body).translation().z;
        assert!((z - 0.1).abs() < 0.01, "ball rests at z = {z}");
        assert!(world.touches_ground(ball.collider));
    }

    #[test]
    fn a_hinge_reports_angle_and_speed_with_the_right_sign() {
        let mut world = World::new();
        let pivot = world.add_anchor(Vector::new(0.0, 0.0, 2.0));
        // A pole standing up from the pivot; gravity tips it, a push about +y tips it toward +x.
        let pole = world.add_capsule(Vector::new(0.0, 0.0, 2.0), Vector::new(0.0, 0.0, 2.6), 0.05, 1000.0);
        let hinge = world.add_revolute(pivot, pole.body, Vector::new(0.0, 0.0, 2.0), Vector::Y, None);
        world.apply_joint_effort(&hinge, 5.0);
        world.step_substeps(SUBSTEPS);
        for _ in 0..10 {
            world.step_substeps(SUBSTEPS);
        }
        let angle = world.joint_position(&hinge);
        assert!(angle > 0.01, "angle {angle}");
        assert!(world.joint_velocity(&hinge) > 0.0);
        // Positive rotation about +y moves the pole's top toward +x.
        assert!(world.body(pole.body).translation().x > 0.0);
    }

    #[test]
    fn a_hinge_angle_is_exact_near_half_a_turn() {
        let mut world = World::new();
        let pivot = world.add_anchor(Vector::new(0.0, 0.0, 2.0));
        let pole = world.add_capsule(Vector::new(0.0, 0.0, 2.0), Vector::new(0.0, 0.0, 2.6), 0.05, 1000.0);
        let hinge = world.add_revolute(pivot, pole.body, Vector::new(0.0, 0.0, 2.0), Vector::Y, None);
        for angle in [0.3f32, 3.1, std::f32::consts::PI - 1e-5, 1e-5 - std::f32::consts::PI, -2.0] {
            world.body_mut(pole.body).set_rotation(Rotation::from_axis_angle(Vector::Y, angle), true);
            let measured = world.joint_position(&hinge);
            assert!((measured - angle).abs() < 2e-6, "posed at {angle}, measured {measured}");
        }
    }

    #[test]
    fn a_slider_respects_its_limits_and_reports_position() {
        let mut world = World::new();
        let rail = world.add_anchor(Vector::new(0.0, 0.0, 1.0));
        let cart = world.add_box(Vector::new(0.0, 0.0, 1.0), Vector::splat(0.1), 1000.0);
        let slider =
            world.add_prismatic(rail, cart.body, Vector::new(0.0, 0.0, 1.0), Vector::X, Some([-0.5, 0.5]));
        for _ in 0..100 {
            world.apply_joint_effort(&slider, 200.0);
            world.step_substeps(SUBSTEPS);
        }
        let x = world.joint_position(&slider);
        assert!((x - 0.5).abs() < 0.02, "slider at {x}");
        assert!((world.body(cart.body).translation().x - x).abs() < 1e-4);
        assert!(world.joint_velocity(&slider).abs() < 0.1);
    }

    #[test]
    fn primitives_list_every_part_but_the_ground() {
        let mut world = World::new();
        world.add_capsule(Vector::new(0.0, 0.0, 1.0), Vector::new(0.0, 0.0, 1.5), 0.05, 1000.0);
        world.add_sphere(Vector::new(1.0, 0.0, 1.0), 0.2, 1000.0);
        let shapes = world.primitives();
        assert_eq!(shapes.len(), 2);
        match shapes[0] {
            Primitive::Capsule { a, b, radius } => {
                assert!((a[2] - 1.0).abs() < 1e-6 && (b[2] - 1.5).abs() < 1e-6 && radius == 0.05)
            }
            other => panic!("expected a capsule, got {other:?}"),
        }
    }
}
