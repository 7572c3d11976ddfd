//! PyBullet's HalfCheetahBulletEnv: a planar two-legged runner (`half_cheetah.xml`), never ended
//! early; its alive bonus turns -1 when it flips or a thigh or shin touches the floor.

use super::model::{Hinge, Part, Posture, Robot, Root, Shape};
use rapier3d::math::Vector;

/// The torso's height in the build pose.
const TORSO_Z: f32 = 0.7;
const RADIUS: f32 = 0.046;

fn at(x: f32, z: f32) -> Vector {
    Vector::new(x, 0.0, z)
}

/// One leg segment: MuJoCo's body offset from its parent's joint, joint range (rad), torque,
/// stiffness, damping, and capsule (`pos` relative to the joint, `axisangle` about y, half length).
struct Segment {
    name: &'static str,
    offset: (f32, f32),
    range: [f32; 2],
    torque: f32,
    stiffness: f32,
    damping: f32,
    geom_pos: (f32, f32),
    geom_angle: f32,
    half_length: f32,
}

/// Thigh, shin and foot of one leg hanging from the torso; the thigh becomes part `first`.
fn leg(first: usize, segments: [Segment; 3]) -> Vec<Part> {
    let mut joint = at(0.0, TORSO_Z);
    let mut parts = Vec::new();
    for (k, s) in segments.into_iter().enumerate() {
        joint += at(s.offset.0, s.offset.1);
        let parent = if k == 0 { 0 } else { first + k - 1 };
        let center = joint + at(s.geom_pos.0, s.geom_pos.1);
        parts.push(Part {
            name: s.name,
            shapes: vec![Shape::capsule_about_y(center, s.geom_angle, s.half_length, RADIUS)],
            hinge: Some(Hinge {
                parent,
                anchor: joint,
                axis: Vector::Y,
                range: s.range,
                torque: s.torque,
                spring: Some((s.stiffness, s.damping)),
            }),
        });
    }
    parts
}

/// -1 once it pitches past 1 rad or a thigh or shin touches the floor (contact order below).
fn alive(posture: &Posture) -> f32 {
    let [_, fshin, fthigh, _, bshin, bthigh] = posture.contacts else { return -1.0 };
    if posture.pitch.abs() < 1.0 && !(fshin | fthigh | bshin | bthigh) {
        1.0
    } else {
        -1.0
    }
}

pub fn robot() -> Robot {
    let torso = Part {
        name: "torso",
        shapes: vec![
            Shape::Capsule { from: at(-0.5, TORSO_Z), to: at(0.5, TORSO_Z), radius: RADIUS },
            Shape::capsule_about_y(at(0.6, TORSO_Z + 0.1), 0.87, 0.15, RADIUS),
        ],
        hinge: None,
    };
    #[rustfmt::skip]
    let back = [
        Segment { name: "bthigh", offset: (-0.5, 0.0), range: [-0.52, 1.05], torque: 108.0, stiffness: 240.0, damping: 6.0, geom_pos: (0.1, -0.13), geom_angle: -3.8, half_length: 0.145 },
        Segment { name: "bshin", offset: (0.16, -0.25), range: [-0.785, 0.785], torque: 81.0, stiffness: 180.0, damping: 4.5, geom_pos: (-0.14, -0.07), geom_angle: -2.03, half_length: 0.15 },
        Segment { name: "bfoot", offset: (-0.28, -0.14), range: [-0.4, 0.785], torque: 54.0, stiffness: 120.0, damping: 3.0, geom_pos: (0.03, -0.097), geom_angle: -0.27, half_length: 0.094 },
    ];
    #[rustfmt::skip]
    let front = [
        Segment { name: "fthigh", offset: (0.5, 0.0), range: [-1.5, 0.8], torque: 126.0, stiffness: 180.0, damping: 4.5, geom_pos: (-0.07, -0.12), geom_angle: 0.52, half_length: 0.133 },
        Segment { name: "fshin", offset: (-0.14, -0.24), range: [-1.2, 1.1], torque: 54.0, stiffness: 120.0, damping: 3.0, geom_pos: (0.065, -0.09), geom_angle: -0.6, half_length: 0.106 },
        Segment { name: "ffoot", offset: (0.13, -0.18), range: [-3.1, -0.3], torque: 27.0, stiffness: 60.0, damping: 1.5, geom_pos: (0.045, -0.07), geom_angle: -0.6, half_length: 0.07 },
    ];
    let mut parts = vec![torso];
    parts.extend(leg(1, back));
    parts.extend(leg(4, front));
    Robot {
        name: "halfcheetah",
        description: "PyBullet HalfCheetah: planar runner, 6 sprung hinges (27-126 N m); never ends early",
        root: Root::Planar,
        parts,
        contact_parts: vec!["ffoot", "fshin", "fthigh", "bfoot", "bshin", "bthigh"],
        alive,
        ends_when_dead: false,
        electricity_scale: 1.0,
        friction: None,
        self_collision: false,
        solver_iterations: 4,
    }
}
