//! A [`Robot`] built in a rapier world: one body per part, one impulse hinge per joint, torques
//! applied as equal and opposite torques on the two bodies of a hinge.
//!
//! Impulse joints rather than multibody joints: the Hopper's chain steps 2.6x faster with them
//! (`cargo bench -p cemd-actor --bench locomotion`, figures in BENCHMARKS.md; REFERENCE.md saw
//! 10k vs 4.2k env steps/s), and the planar root is just a locked-axes torso.

use super::model::{Robot, Root, Shape};
use crate::env::Primitive;
use crate::physics::{Joint, World, DEFAULT_DENSITY};
use rapier3d::prelude::*;

/// Mass (kg) and principal inertia (kg m^2) of a shapeless link part, the carrier between two
/// hinges that share a pivot. The inertia plays the role of MuJoCo's joint armature (0.02 on the
/// Humanoid's abdomen) and keeps rapier's impulse solver well conditioned (0.1 kg overshot the
/// limits more).
const LINK_MASS: f32 = 0.25;
const LINK_INERTIA: f32 = 0.02;

/// The simulated robot of one episode.
pub struct Articulation {
    world: World,
    /// One body per part, in part order (index 0: the torso).
    bodies: Vec<RigidBodyHandle>,
    /// One hinge per joint, in observation order.
    joints: Vec<Joint>,
    /// With self-collision: keeps a part from colliding with its ancestors.
    filter: Option<AncestorFilter>,
    /// Per joint: `(rest angle, stiffness, damping)` of its passive spring, if any.
    springs: Vec<Option<(f32, f32, f32)>>,
    /// Per joint: the motor torque of the current control step (N m).
    torques: Vec<f32>,
}

/// PyBullet's `URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS`: parts collide with each other
/// unless one is an ancestor of the other. Bodies carry `part index + 1` as user data.
struct AncestorFilter {
    parts: usize,
    /// `related[a * parts + b]`: a is an ancestor of b or b of a (or a == b).
    related: Vec<bool>,
}

impl AncestorFilter {
    fn new(robot: &Robot) -> Self {
        let parts = robot.parts.len();
        let mut related = vec![false; parts * parts];
        for child in 0..parts {
            let mut ancestor = Some(child);
            while let Some(a) = ancestor {
                related[a * parts + child] = true;
                related[child * parts + a] = true;
                ancestor = robot.parts[a].hinge.map(|h| h.parent);
            }
        }
        Self { parts, related }
    }

    fn part_of(&self, context: &PairFilterContext, body: Option<RigidBodyHandle>) -> Option<usize> {
        let index = context.bodies.get(body?)?.user_data.checked_sub(1)?;
        usize::try_from(index).ok().filter(|&i| i < self.parts)
    }
}

impl PhysicsHooks for AncestorFilter {
    fn filter_contact_pair(&self, context: &PairFilterContext) -> Option<SolverFlags> {
        let a = self.part_of(context, context.rigid_body1);
        let b = self.part_of(context, context.rigid_body2);
        match (a, b) {
            (Some(a), Some(b)) if self.related[a * self.parts + b] => None,
            _ => Some(SolverFlags::COMPUTE_RIGID_IMPULSES),
        }
    }
}

impl Articulation {
    /// Builds the robot with its joints at `angles` (observation order) and every body at rest.
    /// A fresh world per episode carries no solver state over, so episodes are reproducible.
    pub fn build(robot: &Robot, angles: &[f32]) -> Self {
        let mut world = World::new();
        world.physics.integration_parameters.num_solver_iterations = robot.solver_iterations;
        world.set_self_collision(robot.self_collision);
        let mut bodies = Vec::with_capacity(robot.parts.len());
        let mut joints = Vec::with_capacity(robot.joint_count());
        let filter = robot.self_collision.then(|| AncestorFilter::new(robot));
        for (index, part) in robot.parts.iter().enumerate() {
            let origin = part.hinge.map_or(Vector::ZERO, |h| h.anchor);
            let body = add_part_body(&mut world, &part.shapes, origin);
            world.body_mut(body).user_data = index as u128 + 1;
            if filter.is_some() {
                for &collider in world.body(body).colliders().to_vec().iter() {
                    world.physics.colliders[collider].set_active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS);
                }
            }
            // Only the torso is locked: the hinges keep the rest planar (to within a centimetre).
            // Locking any axis of the leg parts as well makes rapier's joint solver blow the
            // chain apart on contact (tried: all of them, translation y alone, rotations alone).
            if robot.root == Root::Planar && part.hinge.is_none() {
                world.lock_to_xz_plane(body);
            }
            if let Some(friction) = robot.friction {
                for &collider in world.body(body).colliders().to_vec().iter() {
                    world.physics.colliders[collider].set_friction(friction);
                }
            }
            if let Some(hinge) = &part.hinge {
                let joint = world.add_revolute(
                    bodies[hinge.parent],
                    body,
                    hinge.anchor,
                    hinge.axis,
                    Some(hinge.range),
                );
                joints.push(joint);
            }
            bodies.push(body);
        }
        // Joint frames are fixed in the build pose above; now bend the joints to `angles`.
        for (&body, displacement) in bodies.iter().zip(robot.displacements(angles)) {
            let pose = displacement * *world.body(body).position();
            world.body_mut(body).set_position(pose, true);
        }
        let springs = robot.hinges().map(|h| h.spring.map(|(k, c)| (h.rest_angle(0.0), k, c))).collect();
        let torques = vec![0.0; joints.len()];
        Self { world, bodies, joints, filter, springs, torques }
    }

    /// Sets one motor torque per joint (N m, observation order) for the next [`Self::step`].
    pub fn apply_torques(&mut self, torques: impl IntoIterator<Item = f32>) {
        for (slot, torque) in self.torques.iter_mut().zip(torques) {
            *slot = torque;
        }
    }

    /// Advances `substeps` physics steps under the motor torques. Passive springs are explicit
    /// torques recomputed every physics step: stable at these stiffnesses (HalfCheetah's stiffest,
    /// 240 N m/rad on a thigh of about 0.07 kg m^2, gives omega * dt = 0.24), and about 20%
    /// cheaper than rapier's implicit joint motors.
    pub fn step(&mut self, substeps: usize) {
        for _ in 0..substeps {
            for (j, joint) in self.joints.iter().enumerate() {
                let mut torque = self.torques[j];
                if let Some((rest, stiffness, damping)) = self.springs[j] {
                    let (angle, speed) = (self.world.joint_position(joint), self.world.joint_velocity(joint));
                    torque -= stiffness * (angle - rest) + damping * speed;
                }
                self.world.apply_joint_effort(joint, torque);
            }
            match &self.filter {
                None => self.world.step_substeps(1),
                Some(filter) => {
                    // World::step_substeps, spelled out to pass the filter.
                    self.world.physics.step_with_events(filter, &());
                    for &body in &self.bodies {
                        let body = self.world.body_mut(body);
                        body.reset_forces(false);
                        body.reset_torques(false);
                    }
                }
            }
        }
    }

    pub fn part(&self, index: usize) -> &RigidBody {
        self.world.body(self.bodies[index])
    }

    pub fn part_mut(&mut self, index: usize) -> &mut RigidBody {
        self.world.body_mut(self.bodies[index])
    }

    pub fn part_count(&self) -> usize {
        self.bodies.len()
    }

    /// Joint `j`'s angle (rad) and speed (rad/s).
    pub fn joint_state(&self, j: usize) -> (f32, f32) {
        let joint = &self.joints[j];
        (self.world.joint_position(joint), self.world.joint_velocity(joint))
    }

    /// Whether any collider of the part touches the floor.
    pub fn touches_floor(&self, part: usize) -> bool {
        self.world.body(self.bodies[part]).colliders().iter().any(|&c| self.world.touches_ground(c))
    }

    /// Whether every body's state is finite.
    pub fn is_finite(&self) -> bool {
        self.world.is_finite()
    }

    pub fn primitives(&self) -> Vec<Primitive> {
        self.world.primitives()
    }
}

/// A dynamic body carrying the part's shapes; its origin is the first shape's centre. A part
/// without shapes is a link at the origin of its hinge.
fn add_part_body(world: &mut World, shapes: &[Shape], origin: Vector) -> RigidBodyHandle {
    let Some(first) = shapes.first() else {
        let body = world.add_dynamic_body(origin);
        let link = MassProperties::new(Vector::ZERO, LINK_MASS, Vector::splat(LINK_INERTIA));
        world.body_mut(body).set_additional_mass_properties(link, true);
        return body;
    };
    let body = match *first {
        Shape::Capsule { from, to, radius } => world.add_capsule(from, to, radius, DEFAULT_DENSITY).body,
        Shape::Sphere { center, radius } => world.add_sphere(center, radius, DEFAULT_DENSITY).body,
    };
    for shape in &shapes[1..] {
        match *shape {
            Shape::Capsule { from, to, radius } => {
                world.attach_capsule(body, from, to, radius, DEFAULT_DENSITY);
            }
            Shape::Sphere { center, radius } => {
                let local = Pose::from_translation(center - world.body(body).translation());
                world.attach(body, ColliderBuilder::ball(radius), local, DEFAULT_DENSITY);
            }
        }
    }
    body
}
