//! PyBullet's HopperBulletEnv: a one-legged planar hopper (`hopper.xml`).

use super::model::{Hinge, Part, Posture, Robot, Root, Shape};
use rapier3d::math::Vector;

/// Hinge axis of every planar joint (MuJoCo's `0 -1 0`).
pub const PLANAR_AXIS: Vector = Vector::new(0.0, -1.0, 0.0);

fn at(x: f32, z: f32) -> Vector {
    Vector::new(x, 0.0, z)
}

/// A capsule in the x-z plane.
pub(super) fn segment(from: (f32, f32), to: (f32, f32), radius: f32) -> Shape {
    Shape::Capsule { from: at(from.0, from.1), to: at(to.0, to.1), radius }
}

/// The torso of the Hopper and Walker2D: z 1.45 -> 1.05.
pub(super) fn torso() -> Part {
    Part { name: "torso", shapes: vec![segment((0.0, 1.45), (0.0, 1.05), 0.05)], hinge: None }
}

/// Thigh, leg and foot of the Hopper and Walker2D, hanging from the torso (part 0); the thigh
/// will be part `first`; `foot_x` is the foot capsule's x extent.
pub(super) fn leg(
    first: usize,
    names: [&'static str; 3],
    foot_x: (f32, f32),
    torques: [f32; 3],
) -> [Part; 3] {
    let hinge = |parent, z, range, torque| Hinge::degrees(parent, at(0.0, z), PLANAR_AXIS, range, torque);
    [
        Part {
            name: names[0],
            shapes: vec![segment((0.0, 1.05), (0.0, 0.6), 0.05)],
            hinge: Some(hinge(0, 1.05, [-150.0, 0.0], torques[0])),
        },
        Part {
            name: names[1],
            shapes: vec![segment((0.0, 0.6), (0.0, 0.1), 0.04)],
            hinge: Some(hinge(first, 0.6, [-150.0, 0.0], torques[1])),
        },
        Part {
            name: names[2],
            shapes: vec![segment((foot_x.0, 0.1), (foot_x.1, 0.1), 0.06)],
            hinge: Some(hinge(first + 1, 0.1, [-45.0, 45.0], torques[2])),
        },
    ]
}

/// Alive while the torso is above 0.8 m and pitched less than 1 rad (Hopper and Walker2D).
pub(super) fn upright(posture: &Posture) -> f32 {
    if posture.z > 0.8 && posture.pitch.abs() < 1.0 {
        1.0
    } else {
        -1.0
    }
}

pub fn robot() -> Robot {
    let mut parts = vec![torso()];
    parts.extend(leg(1, ["thigh", "leg", "foot"], (-0.13, 0.26), [75.0; 3]));
    Robot {
        name: "hopper",
        description: "PyBullet Hopper: one planar leg, 3 hinges of 75 N m; ends when the torso drops below 0.8 m or pitches past 1 rad",
        root: Root::Planar,
        parts,
        contact_parts: vec!["foot"],
        alive: upright,
        ends_when_dead: true,
        electricity_scale: 1.0,
        friction: None,
        self_collision: false,
        solver_iterations: 4,
    }
}
