//! PyBullet's AntBulletEnv: a four-legged free-floating torso (`ant.xml`).

use super::model::{Hinge, Part, Posture, Robot, Root, Shape};
use rapier3d::math::Vector;

const TORSO_Z: f32 = 0.75;
const LEG_RADIUS: f32 = 0.08;
const TORQUE: f32 = 250.0;

/// One leg along the diagonal `(dx, dy)` (each +-1): a hip turning about z, then an ankle
/// turning the leg down, named after PyBullet's foot list.
fn leg(first: usize, names: [&'static str; 2], dx: f32, dy: f32) -> [Part; 2] {
    let step = |k: f32| Vector::new(0.2 * k * dx, 0.2 * k * dy, TORSO_Z);
    // Turning positively about z x (leg direction) lowers the leg. MuJoCo flips that axis on
    // the two legs at x < 0 and negates their range: kept, so angles read as PyBullet's.
    let sign = dx;
    let ankle_axis = Vector::Z.cross(Vector::new(dx, dy, 0.0)) * sign;
    let ankle_range = if sign > 0.0 { [30.0, 100.0] } else { [-100.0, -30.0] };
    [
        Part {
            name: names[0],
            shapes: vec![Shape::Capsule { from: step(1.0), to: step(2.0), radius: LEG_RADIUS }],
            hinge: Some(Hinge::degrees(0, step(1.0), Vector::Z, [-40.0, 40.0], TORQUE)),
        },
        Part {
            name: names[1],
            shapes: vec![Shape::Capsule { from: step(2.0), to: step(4.0), radius: LEG_RADIUS }],
            hinge: Some(Hinge::degrees(first, step(2.0), ankle_axis, ankle_range, TORQUE)),
        },
    ]
}

fn alive(posture: &Posture) -> f32 {
    if posture.z > 0.26 {
        1.0
    } else {
        -1.0
    }
}

pub fn robot() -> Robot {
    let center = Vector::new(0.0, 0.0, TORSO_Z);
    let diagonals = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)];
    let mut torso = vec![Shape::Sphere { center, radius: 0.25 }];
    // The fixed upper leg segments (MuJoCo's `aux` geoms) belong to the torso.
    torso.extend(diagonals.iter().map(|&(dx, dy)| Shape::Capsule {
        from: center,
        to: Vector::new(0.2 * dx, 0.2 * dy, TORSO_Z),
        radius: LEG_RADIUS,
    }));
    let names = [
        ["front_left_leg", "front_left_foot"],
        ["front_right_leg", "front_right_foot"],
        ["left_back_leg", "left_back_foot"],
        ["right_back_leg", "right_back_foot"],
    ];
    let mut parts = vec![Part { name: "torso", shapes: torso, hinge: None }];
    for (k, (&(dx, dy), names)) in diagonals.iter().zip(names).enumerate() {
        parts.extend(leg(1 + 2 * k, names, dx, dy));
    }
    Robot {
        name: "ant",
        description:
            "PyBullet Ant: free torso on four 2-hinge legs of 250 N m; ends when the torso drops below 0.26 m",
        root: Root::Free,
        parts,
        contact_parts: vec!["front_left_foot", "front_right_foot", "left_back_foot", "right_back_foot"],
        alive,
        ends_when_dead: true,
        electricity_scale: 1.0,
        friction: Some(1.5),
        self_collision: false,
        solver_iterations: 6,
    }
}
