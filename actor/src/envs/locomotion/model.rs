//! A robot described as data: rigid parts made of capsules and spheres, joined in a tree by
//! torque-driven hinges, plus the task rules that differ between the PyBullet robots.
//!
//! Everything is given in **world coordinates in the build pose** (every joint at angle 0, every
//! part unrotated), the way the MuJoCo files of these robots read once their local offsets are
//! summed. Part 0 is the torso (the root); every other part hangs from its parent by exactly one
//! hinge, and parts are listed parents first in the order of PyBullet's `ordered_joints`, so
//! joint `j` of the observation is the hinge of part `j + 1`.

use rapier3d::math::{Pose, Rotation, Vector};

/// A collision shape of a part, in world coordinates in the build pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Capsule { from: Vector, to: Vector, radius: f32 },
    Sphere { center: Vector, radius: f32 },
}

impl Shape {
    /// A MuJoCo `capsule` given by `pos`, `axisangle="0 1 0 angle"` and `size="radius half_length"`
    /// (HalfCheetah's notation): the capsule's z axis turned by `angle` about y.
    pub fn capsule_about_y(center: Vector, angle: f32, half_length: f32, radius: f32) -> Self {
        let direction = Vector::new(angle.sin(), 0.0, angle.cos());
        Shape::Capsule {
            from: center - direction * half_length,
            to: center + direction * half_length,
            radius,
        }
    }
}

/// A torque-driven hinge from a part's parent to the part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hinge {
    /// Index of the parent part (always lower than the child's).
    pub parent: usize,
    /// Pivot in world coordinates in the build pose.
    pub anchor: Vector,
    /// Rotation axis in world coordinates in the build pose; the angle grows as the child turns
    /// positively about it relative to the parent.
    pub axis: Vector,
    /// `[low, high]` in radians.
    pub range: [f32; 2],
    /// Torque in N m for a unit action (PyBullet's `power * gear`).
    pub torque: f32,
    /// Passive spring toward the build pose (angle 0, or the nearest limit when the range
    /// excludes 0): `(stiffness N m/rad, damping N m s/rad)`.
    pub spring: Option<(f32, f32)>,
}

impl Hinge {
    /// A hinge without a passive spring, its range in degrees (as the MJCF files write it).
    pub fn degrees(parent: usize, anchor: Vector, axis: Vector, range_deg: [f32; 2], torque: f32) -> Self {
        let range = [range_deg[0].to_radians(), range_deg[1].to_radians()];
        Self { parent, anchor, axis: axis.normalize(), range, torque, spring: None }
    }

    /// The angle episodes start around: 0 (the build pose), moved inside the range by the reset
    /// noise margin when the range excludes it (HalfCheetah's front foot, the Ant's ankles), so a
    /// reset never starts a joint beyond its limit.
    pub fn rest_angle(&self, margin: f32) -> f32 {
        0.0_f32.clamp(self.range[0] + margin, self.range[1] - margin)
    }

    /// PyBullet's scaled joint position: -1 at the low limit, +1 at the high one.
    pub fn scaled_position(&self, angle: f32) -> f32 {
        let mid = 0.5 * (self.range[0] + self.range[1]);
        2.0 * (angle - mid) / (self.range[1] - self.range[0])
    }
}

/// One rigid part.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub name: &'static str,
    /// Empty for a link: the light carrier between hinges that share a pivot (a hip's x, z
    /// and y hinges), as PyBullet's MJCF importer inserts one per extra joint of a body.
    pub shapes: Vec<Shape>,
    /// `None` for the torso only.
    pub hinge: Option<Hinge>,
}

/// How the torso is attached to the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Root {
    /// PyBullet's slide-x, slide-z, hinge-y root: every part stays in the x-z plane.
    Planar,
    /// A free-floating torso (Ant, Humanoid).
    Free,
}

/// What the alive bonus may look at.
#[derive(Debug, Clone, Copy)]
pub struct Posture<'a> {
    /// Torso height (m).
    pub z: f32,
    /// Torso pitch (rad, rotation about y).
    pub pitch: f32,
    /// Contact flags of the robot's contact parts, in [`Robot::contact_parts`] order.
    pub contacts: &'a [bool],
}

/// A complete PyBullet-style robot task.
#[derive(Debug, Clone)]
pub struct Robot {
    pub name: &'static str,
    pub description: &'static str,
    pub root: Root,
    pub parts: Vec<Part>,
    /// Parts whose floor contact is observed (PyBullet's `foot_list`), by name.
    pub contact_parts: Vec<&'static str>,
    /// The alive bonus (PyBullet's `alive_bonus`).
    pub alive: fn(&Posture) -> f32,
    /// Whether the episode ends once the alive bonus is negative.
    pub ends_when_dead: bool,
    /// Multiplies both electricity terms (Humanoid: 4.25).
    pub electricity_scale: f32,
    /// Friction coefficient of the robot's surfaces (`None`: the ground's).
    pub friction: Option<f32>,
    /// Whether parts collide with each other (never with their ancestors, as in PyBullet).
    pub self_collision: bool,
    /// Rapier solver iterations per physics step: its default of 4; 6 for the Ant, whose
    /// 250 N m ankles overshot their limits by 0.15 rad with 4; 8 for the Humanoid, whose chained
    /// hip and abdomen hinges overshot theirs by up to 0.45 rad with 4.
    pub solver_iterations: usize,
}

impl Robot {
    /// The hinges in observation order (part order, torso excluded).
    pub fn hinges(&self) -> impl Iterator<Item = &Hinge> {
        self.parts.iter().filter_map(|part| part.hinge.as_ref())
    }

    pub fn joint_count(&self) -> usize {
        self.hinges().count()
    }

    /// PyBullet's observation size: 8 torso values, 2 per joint, 1 per contact part.
    pub fn obs_dim(&self) -> usize {
        8 + 2 * self.joint_count() + self.contact_parts.len()
    }

    pub fn part_index(&self, name: &str) -> Option<usize> {
        self.parts.iter().position(|part| part.name == name)
    }

    /// Each part's rigid displacement from the build pose when the joints sit at `angles`
    /// (forward kinematics with a fixed torso): `world_now = displacement * world_build`.
    pub fn displacements(&self, angles: &[f32]) -> Vec<Pose> {
        let mut out: Vec<Pose> = Vec::with_capacity(self.parts.len());
        let mut angles = angles.iter();
        for part in &self.parts {
            let displacement = match &part.hinge {
                None => Pose::IDENTITY,
                Some(hinge) => {
                    let angle = angles.next().copied().unwrap_or(0.0);
                    let about_anchor = Pose::from_translation(hinge.anchor)
                        * Pose::from_rotation(Rotation::from_axis_angle(hinge.axis, angle))
                        * Pose::from_translation(-hinge.anchor);
                    out[hinge.parent] * about_anchor
                }
            };
            out.push(displacement);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_position_maps_the_range_to_minus_one_one() {
        let hinge = Hinge::degrees(0, Vector::ZERO, Vector::Y, [-150.0, 0.0], 1.0);
        assert!((hinge.scaled_position(-150f32.to_radians()) + 1.0).abs() < 1e-6);
        assert!((hinge.scaled_position(0.0) - 1.0).abs() < 1e-6);
        assert!(hinge.scaled_position(-75f32.to_radians()).abs() < 1e-6);
    }

    #[test]
    fn rest_angle_stays_inside_the_range_by_the_margin() {
        let both_sides = Hinge::degrees(0, Vector::ZERO, Vector::Y, [-45.0, 45.0], 1.0);
        assert_eq!(both_sides.rest_angle(0.1), 0.0);
        let excludes_zero = Hinge::degrees(0, Vector::ZERO, Vector::Y, [30.0, 100.0], 1.0);
        assert!((excludes_zero.rest_angle(0.1) - (30f32.to_radians() + 0.1)).abs() < 1e-6);
    }
}
