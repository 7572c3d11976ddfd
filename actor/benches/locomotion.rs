//! Speed of the locomotion suite on one thread.
//!
//! - `env_step/<robot>`: one control step of the registered task (4 physics substeps, observation
//!   and reward) with uniform random actions, resetting when an episode ends, as
//!   `cemd-actor bench` and gymnasium's random-agent loops do.
//! - `joint_model/<impulse|multibody>`: the Hopper's chain (same parts, hinges, limits and random
//!   torques) built with rapier impulse joints, as the suite does, or with multibody joints: the
//!   measurement behind the choice of impulse joints. The torso is free in both (the planar lock
//!   was not tried on a multibody root), and the chain is rebuilt once the torso drops below 0.8 m.
//!
//! Run: `cargo bench -p cemd-actor --bench locomotion`.

use cemd_actor::envs::locomotion::{self, hopper, model::Shape};
use cemd_actor::physics::{World, DEFAULT_DENSITY, SUBSTEPS};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use std::hint::black_box;

fn env_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_step");
    for info in locomotion::registry() {
        let mut env = locomotion::make(info.name).expect("registered");
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut action = vec![0.0; info.act_dim];
        env.reset(rng.random());
        group.bench_function(info.name, |b| {
            b.iter(|| {
                action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..=1.0));
                let result = env.step(&action).expect("valid action");
                if result.terminated || result.truncated {
                    env.reset(rng.random());
                }
                black_box(result.reward)
            })
        });
    }
    group.finish();
}

/// The Hopper's chain in a fresh world: bodies in part order, hinges with their torques.
struct Chain {
    world: World,
    bodies: Vec<RigidBodyHandle>,
    /// (parent body, child body, world axis in the build pose, torque per unit action)
    hinges: Vec<(RigidBodyHandle, RigidBodyHandle, Vector, f32)>,
}

fn hopper_chain(multibody: bool) -> Chain {
    let robot = hopper::robot();
    let mut world = World::new();
    let mut bodies = Vec::new();
    let mut hinges = Vec::new();
    for part in &robot.parts {
        let Shape::Capsule { from, to, radius } = part.shapes[0] else {
            unreachable!("hopper parts are capsules")
        };
        let body = world.add_capsule(from, to, radius, DEFAULT_DENSITY).body;
        if let Some(hinge) = &part.hinge {
            let parent = bodies[hinge.parent];
            if multibody {
                let local = |b: RigidBodyHandle| hinge.anchor - world.body(b).translation();
                let joint = RevoluteJointBuilder::new(hinge.axis)
                    .local_anchor1(local(parent))
                    .local_anchor2(local(body))
                    .limits(hinge.range)
                    .contacts_enabled(false);
                world.physics.multibody_joints.insert(parent, body, joint, true).expect("a tree");
            } else {
                world.add_revolute(parent, body, hinge.anchor, hinge.axis, Some(hinge.range));
            }
            hinges.push((parent, body, hinge.axis, hinge.torque));
        }
        bodies.push(body);
    }
    Chain { world, bodies, hinges }
}

fn joint_model(c: &mut Criterion) {
    let mut group = c.benchmark_group("joint_model");
    for (name, multibody) in [("impulse", false), ("multibody", true)] {
        let mut chain = hopper_chain(multibody);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        group.bench_function(name, |b| {
            b.iter(|| {
                for &(parent, child, axis, torque) in &chain.hinges {
                    let world_axis = *chain.world.body(parent).rotation() * axis;
                    let effort = world_axis * torque * rng.random_range(-1.0..=1.0);
                    chain.world.body_mut(child).add_torque(effort, true);
                    chain.world.body_mut(parent).add_torque(-effort, true);
                }
                chain.world.step_substeps(SUBSTEPS);
                if chain.world.body(chain.bodies[0]).translation().z < 0.8 {
                    chain = hopper_chain(multibody);
                }
                black_box(chain.world.body(chain.bodies[0]).translation().z)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, env_step, joint_model);
criterion_main!(benches);
