//! A [`Robot`] built in a rapier world: one body per part, one impulse hinge per joint, torques
//! applied as equal and opposite torques on the two bodies of a hinge.
//!
//! Impulse joints rather than multibody joints: a Hopper-like chain steps at about 10k env steps/s
//! with impulse joints against 4.2k with multibody ones (REFERENCE.md section 3; the suite's own
//! figures are in BENCHMARKS.md), and the planar root is just a locked-axes torso.

use super::model::{Robot, Root, Shape};
use crate::env::Primitive;
use crate::physics::{Joint, World, DEFAULT_DENSITY};
use rapier3d::prelude::*;

/// The simulated robot of one episode.
pub struct Articulation {
    world: World,
    /// One body per part, in part order (index 0: the torso).
    bodies: Vec<RigidBodyHandle>,
    /// One hinge per joint, in observation order.
    joints: Vec<Joint>,
}

impl Articulation {
    /// Builds the robot with its joints at `angles` (observation order) and every body at rest.
    /// A fresh world per episode carries no solver state over, so episodes are reproducible.
    pub fn build(robot: &Robot, angles: &[f32]) -> Self {
        let mut world = World::new();
        world.set_self_collision(robot.self_collision);
        let mut bodies = Vec::with_capacity(robot.parts.len());
        let mut joints = Vec::with_capacity(robot.joint_count());
        for part in &robot.parts {
            let body = add_part_body(&mut world, &part.shapes);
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
                if let Some((stiffness, damping)) = hinge.spring {
                    world.set_joint_spring(&joint, hinge.rest_angle(0.0), stiffness, damping);
                }
                joints.push(joint);
            }
            bodies.push(body);
        }
        // Joint frames are fixed in the build pose above; now bend the joints to `angles`.
        for (&body, displacement) in bodies.iter().zip(robot.displacements(angles)) {
            let pose = displacement * *world.body(body).position();
            world.body_mut(body).set_position(pose, true);
        }
        Self { world, bodies, joints }
    }

    /// Applies one torque per joint (N m, observation order) for the next [`Self::step`].
    pub fn apply_torques(&mut self, torques: impl IntoIterator<Item = f32>) {
        for (joint, torque) in self.joints.iter().zip(torques) {
            self.world.apply_joint_effort(joint, torque);
        }
    }

    /// Advances `substeps` physics steps with the torques applied since the last call.
    pub fn step(&mut self, substeps: usize) {
        self.world.step_substeps(substeps);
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

/// A dynamic body carrying the part's shapes; its origin is the first shape's centre.
fn add_part_body(world: &mut World, shapes: &[Shape]) -> RigidBodyHandle {
    let body = match shapes[0] {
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
