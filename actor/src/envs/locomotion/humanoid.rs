//! PyBullet's HumanoidBulletEnv: 17 hinges, self-collision on (`humanoid_symmetric.xml`).
//!
//! A body with several joints in the MJCF file (abdomen, hips, shoulders) becomes a chain of
//! hinges through shapeless link parts sharing the pivot, as PyBullet's importer does. Each foot
//! sphere is welded to its shin, so a foot contact is the shin-and-foot part touching the floor.

use super::model::{Hinge, Part, Posture, Robot, Root, Shape};
use rapier3d::math::Vector;

const TORSO_Z: f32 = 1.4;
const ABDOMEN: f32 = 41.0;
const HIP: f32 = 41.0;
const HIP_Y: f32 = 123.0;
const KNEE: f32 = 82.0;
const ARM: f32 = 30.75;

fn v(x: f32, y: f32, z: f32) -> Vector {
    Vector::new(x, y, z)
}

fn capsule(from: Vector, to: Vector, radius: f32) -> Shape {
    Shape::Capsule { from, to, radius }
}

fn hinge(parent: usize, anchor: Vector, axis: Vector, range_deg: [f32; 2], torque: f32) -> Option<Hinge> {
    Some(Hinge::degrees(parent, anchor, axis, range_deg, torque))
}

fn link(name: &'static str, hinge: Option<Hinge>) -> Part {
    Part { name, shapes: Vec::new(), hinge }
}

/// Hip links, thigh and shin (with the foot) of one leg; `side` is -1 for the right, +1 for the
/// left, and the first hip link becomes part `first`. The left leg's x and z axes are mirrored.
fn leg(first: usize, side: f32, names: [&'static str; 4]) -> [Part; 4] {
    let hip = v(-0.01, 0.1 * side, 0.935);
    let knee = hip + v(0.0, -0.01 * side, -0.403);
    let (x_axis, z_axis) = if side < 0.0 { (Vector::X, Vector::Z) } else { (-Vector::X, -Vector::Z) };
    [
        link(names[0], hinge(3, hip, x_axis, [-25.0, 5.0], HIP)),
        link(names[1], hinge(first, hip, z_axis, [-60.0, 35.0], HIP)),
        Part {
            name: names[2],
            shapes: vec![capsule(hip, hip + v(0.0, -0.01 * side, -0.34), 0.06)],
            hinge: hinge(first + 1, hip, Vector::Y, [-110.0, 20.0], HIP_Y),
        },
        Part {
            name: names[3],
            shapes: vec![
                capsule(knee, knee + v(0.0, 0.0, -0.3), 0.049),
                Shape::Sphere { center: knee + v(0.0, 0.0, -0.35), radius: 0.075 },
            ],
            hinge: hinge(first + 2, knee + v(0.0, 0.0, 0.02), -Vector::Y, [-160.0, -2.0], KNEE),
        },
    ]
}

/// Shoulder link, upper and lower arm (with the hand) of one arm hanging from the torso;
/// `side` is -1 for the right, +1 for the left.
fn arm(first: usize, side: f32, names: [&'static str; 3]) -> [Part; 3] {
    let shoulder = v(0.0, 0.17 * side, TORSO_Z + 0.06);
    let elbow = shoulder + v(0.18, 0.18 * side, -0.18);
    // MuJoCo's right arm: shoulder1 (2 1 1), shoulder2 (0 -1 1), elbow (0 -1 1), ranges -85..60;
    // the left mirrors y and swaps the range.
    let (range, elbow_axis) =
        if side < 0.0 { ([-85.0, 60.0], v(0.0, -1.0, 1.0)) } else { ([-60.0, 85.0], v(0.0, -1.0, -1.0)) };
    [
        link(names[0], hinge(0, shoulder, v(2.0, -side, 1.0), range, ARM)),
        Part {
            name: names[1],
            shapes: vec![capsule(shoulder, shoulder + v(0.16, 0.16 * side, -0.16), 0.04)],
            hinge: hinge(first, shoulder, v(0.0, side, 1.0), range, ARM),
        },
        Part {
            name: names[2],
            shapes: vec![
                capsule(elbow + v(0.01, -0.01 * side, 0.01), elbow + v(0.17, -0.17 * side, 0.17), 0.031),
                Shape::Sphere { center: elbow + v(0.18, -0.18 * side, 0.18), radius: 0.04 },
            ],
            hinge: hinge(first + 1, elbow, elbow_axis, [-90.0, 50.0], ARM),
        },
    ]
}

fn alive(posture: &Posture) -> f32 {
    if posture.z > 0.78 {
        2.0
    } else {
        -1.0
    }
}

pub fn robot() -> Robot {
    let abdomen = v(-0.01, 0.0, 1.205);
    let waist_z = TORSO_Z - 0.26;
    let pelvis_z = waist_z - 0.165;
    let mut parts = vec![
        Part {
            name: "torso",
            shapes: vec![
                capsule(v(0.0, -0.07, TORSO_Z), v(0.0, 0.07, TORSO_Z), 0.07),
                Shape::Sphere { center: v(0.0, 0.0, TORSO_Z + 0.19), radius: 0.09 },
                capsule(v(-0.01, -0.06, TORSO_Z - 0.12), v(-0.01, 0.06, TORSO_Z - 0.12), 0.06),
            ],
            hinge: None,
        },
        link("abdomen_z_link", hinge(0, abdomen, Vector::Z, [-45.0, 45.0], ABDOMEN)),
        Part {
            name: "lwaist",
            shapes: vec![capsule(v(-0.01, -0.06, waist_z), v(-0.01, 0.06, waist_z), 0.06)],
            hinge: hinge(1, abdomen, Vector::Y, [-75.0, 30.0], ABDOMEN),
        },
        Part {
            name: "pelvis",
            shapes: vec![capsule(v(-0.03, -0.07, pelvis_z), v(-0.03, 0.07, pelvis_z), 0.09)],
            hinge: hinge(2, v(-0.01, 0.0, pelvis_z + 0.1), Vector::X, [-35.0, 35.0], ABDOMEN),
        },
    ];
    parts.extend(leg(4, -1.0, ["right_hip_x_link", "right_hip_z_link", "right_thigh", "right_foot"]));
    parts.extend(leg(8, 1.0, ["left_hip_x_link", "left_hip_z_link", "left_thigh", "left_foot"]));
    parts.extend(arm(12, -1.0, ["right_shoulder_link", "right_upper_arm", "right_lower_arm"]));
    parts.extend(arm(15, 1.0, ["left_shoulder_link", "left_upper_arm", "left_lower_arm"]));
    Robot {
        name: "humanoid",
        description: "PyBullet Humanoid: free torso, 17 hinges (30.75-123 N m), self-collision; ends when the torso drops below 0.78 m",
        root: Root::Free,
        parts,
        contact_parts: vec!["right_foot", "left_foot"],
        alive,
        ends_when_dead: true,
        electricity_scale: 4.25,
        friction: None,
        self_collision: true,
        solver_iterations: 8,
    }
}
