//! PyBullet's Walker2DBulletEnv: the Hopper's torso on two legs (`walker2d.xml`).

use super::hopper::{leg, torso, upright};
use super::model::{Robot, Root};

pub fn robot() -> Robot {
    const TORQUES: [f32; 3] = [40.0, 40.0, 12.0];
    let mut parts = vec![torso()];
    parts.extend(leg(1, ["thigh", "leg", "foot"], (0.0, 0.2), TORQUES));
    parts.extend(leg(4, ["thigh_left", "leg_left", "foot_left"], (0.0, 0.2), TORQUES));
    Robot {
        name: "walker2d",
        description: "PyBullet Walker2D: two planar legs, 6 hinges (40 N m, feet 12); ends when the torso drops below 0.8 m or pitches past 1 rad",
        root: Root::Planar,
        parts,
        contact_parts: vec!["foot", "foot_left"],
        alive: upright,
        ends_when_dead: true,
        electricity_scale: 1.0,
        friction: None,
        self_collision: false,
        solver_iterations: 4,
    }
}
