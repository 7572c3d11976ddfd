//! The learner's tests: gradients against finite differences, the guard, each method's update.

use super::actor::actor_gradients;
use super::critic::critic_gradients;
use super::*;
use crate::kernels::to_host;
use crate::loss::{critic_loss, Targets};
use crate::methods::bc;
use crate::mlp::Grads;
use cemd_proto::action_bounds::ActionBounds;
use cemd_proto::policy::PolicyNet;
use rand::Rng;

const OBS: usize = 3;
const ACT: usize = 2;
const B: usize = 5;

fn tiny() -> (MlpGroup, MlpGroup, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let bounds = ActionBox::symmetric(1.5, ACT).unwrap();
    let actor = MlpGroup::new(&mut rng, 1, &[OBS, 6, 5, ACT], Activation::tanh_onto(&bounds)).unwrap();
    let critic = MlpGroup::new(&mut rng, 2, &[OBS + ACT, 6, 5, 1], Activation::Identity).unwrap();
    let obs: Vec<f32> = (0..B * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
    let sa: Vec<f32> = (0..B * (OBS + ACT)).map(|_| rng.random_range(-1.0..1.0)).collect();
    (actor, critic, obs, sa)
}

/// Every parameter of `net` with its value nudged by `delta` at flat index `i` of parameter `p`.
pub(crate) fn nudged(net: &MlpGroup, p: usize, i: usize, delta: f32) -> MlpGroup {
    let mut out = net.deep_clone().unwrap();
    let (l, is_bias) = (p / 2, p % 2 == 1);
    let t = if is_bias { &out.layers[l].bias } else { &out.layers[l].weight };
    let mut v = to_host(t).unwrap();
    v[i] += delta;
    let new = Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap();
    if is_bias {
        out.layers[l].bias = new;
    } else {
        out.layers[l].weight = new;
    }
    out
}

/// Compares analytic gradients with central finite differences over every parameter.
fn check_fd(net: &MlpGroup, grads: &Grads, loss: impl Fn(&MlpGroup) -> f32, what: &str) {
    let flat: Vec<Vec<f32>> =
        grads.iter().flat_map(|(w, b)| [to_host(w).unwrap(), to_host(b).unwrap()]).collect();
    let eps = 1e-3;
    let mut checked = 0;
    for (p, g) in flat.iter().enumerate() {
        for (i, gi) in g.iter().enumerate() {
            let fd = (loss(&nudged(net, p, i, eps)) - loss(&nudged(net, p, i, -eps))) / (2.0 * eps);
            assert!(
                (fd - gi).abs() <= 2e-3 + 2e-2 * gi.abs(),
                "{what}: param {p} index {i}: fd {fd} vs analytic {gi}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, net.num_params());
}

fn critic_fd(weights: LossWeights) {
    let (_, critic, _, sa) = tiny();
    let sa = Tensor::from_slice(&sa, (B, OBS + ACT), &Device::Cpu).unwrap();
    let ones = ones_row(B).unwrap();
    let q = to_host(critic.forward(&sa).unwrap().output()).unwrap();
    // Lower bounds straddling the critics' values: some Q above, some below (away from the kink).
    let y_lb: Vec<f32> =
        (0..B).map(|j| (q[j] + q[B + j]) / 2.0 + if j % 2 == 0 { 0.4 } else { -0.4 }).collect();
    let targets = Targets {
        y_g: (0..B).map(|j| j as f32 * 0.3 - 0.5).collect(),
        y_ub: (weights.lambda_ub > 0.0).then(|| (0..B).map(|j| 1.0 - j as f32 * 0.2).collect()),
        y_lb: (weights.lambda_lb > 0.0).then_some(y_lb),
    };
    let mut buf = Vec::new();
    let (terms, grads) = critic_gradients(&critic, &sa, &targets, &weights, &ones, &mut buf).unwrap();
    if weights.lambda_lb > 0.0 {
        assert!(terms.l_lb > 0.0, "the straddling bounds must put some Q below");
    }
    let loss = |net: &MlpGroup| {
        let q = to_host(net.forward(&sa).unwrap().output()).unwrap();
        critic_loss(&q, &targets, &weights, &mut Vec::new()).total
    };
    check_fd(&critic, &grads, loss, &format!("critic {weights:?}"));
}

#[test]
fn critic_gradient_of_l_g_matches_finite_differences() {
    critic_fd(LossWeights { lambda_ub: 0.0, lambda_lb: 0.0, n_step: 1 });
}

#[test]
fn critic_gradient_of_l_gub_matches_finite_differences() {
    critic_fd(LossWeights { lambda_ub: 1.0, lambda_lb: 0.0, n_step: 1 });
}

#[test]
fn critic_gradient_of_l_lb_matches_finite_differences() {
    critic_fd(LossWeights { lambda_ub: 0.0, lambda_lb: 1.0, n_step: 6 });
    critic_fd(LossWeights { lambda_ub: 0.15, lambda_lb: 0.15, n_step: 6 });
}

#[test]
fn actor_gradient_matches_finite_differences() {
    let (actor, critic, obs, _) = tiny();
    let ones = ones_row(B).unwrap();
    let (loss0, grads) =
        actor_gradients(&actor, &critic, &obs, (OBS, ACT), &ones, &mut Scratch::default()).unwrap();
    let loss = |net: &MlpGroup| {
        actor_gradients(net, &critic, &obs, (OBS, ACT), &ones, &mut Scratch::default()).unwrap().0
    };
    assert_eq!(loss(&actor), loss0);
    check_fd(&actor, &grads, loss, "actor");
}

/// Every parameter of the online networks and the Adam moments, flattened.
fn state(l: &Learner) -> Vec<Vec<f32>> {
    let mut out: Vec<Vec<f32>> = Vec::new();
    for net in [&l.actor, &l.critic, &l.actor_target, &l.critic_target] {
        out.extend(net.named_params().iter().map(|(_, t)| to_host(t).unwrap()));
    }
    for opt in [&l.actor_opt, &l.critic_opt] {
        out.extend(opt.m.iter().chain(&opt.v).cloned());
    }
    out
}

fn all_finite(values: &[Vec<f32>]) -> bool {
    values.iter().flatten().all(|v| v.is_finite())
}

/// A minibatch of `B` rows whose first TD reward is `reward` (finite: replay takes it).
fn poisoned_batch(reward: f32) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut uniform = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
    let mut batch = Batch {
        size: B,
        obs_action: uniform(B * (OBS + ACT)),
        obs: uniform(B * OBS),
        next_obs: uniform(B * OBS),
        reward: vec![1.0; B],
        r_ub: vec![1.0; B],
        not_done: vec![1.0; B],
        ..Batch::default()
    };
    batch.reward[0] = reward;
    batch
}

fn tiny_learner(cfg: LearnerConfig) -> Learner {
    let cfg = LearnerConfig {
        batch_size: B,
        actor_hidden: vec![6],
        critic_hidden: vec![6],
        policy_delay: 1,
        variant: crate::Variant::Cemd1,
        ..cfg
    };
    Learner::new(&cfg, OBS, ACT).unwrap()
}

#[test]
fn l_g_learns_from_hand_computed_n_step_returns_with_td_n_step() {
    // One episode of 6 steps, rewards 1..=6, the last terminal; obs[0] = step.
    let mut replay = ReplayBuffer::new(16, OBS, ACT);
    let obs_of = |t: usize| [t as f32, 0.5, -0.5];
    for t in 0..6 {
        replay
            .push(crate::replay::Transition {
                actor: 0,
                episode: 0,
                step: t as u32,
                obs: &obs_of(t),
                action: &[0.1, -0.1],
                next_obs: &obs_of(t + 1),
                r_g: (t + 1) as f32,
                r_ub: 0.0,
                env_reward: 0.0,
                terminal: t == 5,
            })
            .unwrap();
    }
    let cfg = LearnerConfig { td_n_step: 3, gamma: 0.9, policy_noise: 0.0, ..Default::default() };
    let mut learner = tiny_learner(cfg);
    assert_eq!(learner.config().n_step_walk(), Some((3, 0.9)));
    let mut batch = Batch::default();
    let method = learner.method().clone();
    method.sample(&replay, None, &mut learner.rng, B, learner.cfg.n_step_walk(), &mut batch).unwrap();
    let targets = learner.targets(&batch).unwrap();
    assert!(targets.y_lb.is_none() && targets.y_ub.is_none(), "CEMD-1: L_g alone");
    // min(Q1', Q2')(s, pi'(s)) by hand for one observation.
    let v = |s: &[f32]| {
        let x = Tensor::from_slice(s, (1, OBS), &Device::Cpu).unwrap();
        let a = to_host(learner.actor_target.forward(&x).unwrap().output()).unwrap();
        let sa: Vec<f32> = s.iter().chain(&a).copied().collect();
        let sa = Tensor::from_slice(&sa, (1, OBS + ACT), &Device::Cpu).unwrap();
        let q = to_host(learner.critic_target.forward(&sa).unwrap().output()).unwrap();
        q[0].min(q[1])
    };
    for j in 0..B {
        let t = batch.obs[j * OBS] as usize;
        // Up to 3 rewards, stopping at the terminal step 5 (then no bootstrap).
        let k = 3.min(6 - t);
        let ret: f32 = (0..k).map(|i| 0.9f32.powi(i as i32) * (t + i + 1) as f32).sum();
        let want = if t + k == 6 { ret } else { ret + 0.9f32.powi(k as i32) * v(&obs_of(t + k)) };
        assert!((targets.y_g[j] - want).abs() < 1e-4, "step {t}: {} vs {want}", targets.y_g[j]);
    }
}

#[test]
fn a_poisoned_batch_would_break_the_weights_and_the_guard_keeps_them_as_they_were() {
    for reward in [1e30, 3e38] {
        let mut learner = tiny_learner(LearnerConfig::default());
        learner.update_on_batch(&poisoned_batch(1.0)).unwrap();
        let before = state(&learner);

        // Unguarded, the same critic step poisons the weights or the Adam moments.
        let batch = poisoned_batch(reward);
        let targets = learner.targets(&batch).unwrap();
        let sa = Tensor::from_slice(&batch.obs_action, (B, OBS + ACT), &Device::Cpu).unwrap();
        let (critic, mut opt) = (learner.critic.deep_clone().unwrap(), learner.critic_opt.clone());
        let (terms, grads) =
            critic_gradients(&critic, &sa, &targets, &learner.weights, &learner.ones, &mut Vec::new())
                .unwrap();
        opt.apply(&critic, &grads).unwrap();
        let unguarded: Vec<Vec<f32>> = critic
            .named_params()
            .iter()
            .map(|(_, t)| to_host(t).unwrap())
            .chain(opt.m.iter().chain(&opt.v).cloned())
            .collect();
        assert!(!terms.total.is_finite(), "reward {reward}: loss {}", terms.total);
        assert!(!all_finite(&unguarded), "reward {reward}: the unguarded step stays finite");

        // Guarded: skipped, counted, and every weight and moment is bit for bit the same.
        let updates = learner.num_updates();
        assert!(!learner.update_on_batch(&batch).unwrap(), "reward {reward}: the update was made");
        assert_eq!((learner.num_updates(), learner.skipped_updates()), (updates, 1));
        assert_eq!(state(&learner), before, "reward {reward}: the weights moved");
        assert!(all_finite(&before));
        assert!(learner.export_policy(2).is_ok(), "the policy exports (it is finite)");
        // A good batch afterwards is learned from as usual.
        assert!(learner.update_on_batch(&poisoned_batch(1.0)).unwrap());
        assert_eq!(learner.num_updates(), updates + 1);
    }
}

#[test]
fn a_loss_above_the_limit_is_skipped_and_too_many_in_a_row_stop_the_learner() {
    let mut learner =
        tiny_learner(LearnerConfig { max_loss: 1e6, max_skipped_in_a_row: 3, ..Default::default() });
    let before = state(&learner);
    // Finite, but the critic loss is ~1e8 / B.
    let batch = poisoned_batch(1e4);
    assert!(!learner.update_on_batch(&batch).unwrap());
    assert!(!learner.update_on_batch(&batch).unwrap());
    assert_eq!(state(&learner), before);
    let err = learner.update_on_batch(&batch).unwrap_err();
    assert!(matches!(err, LearnerError::Diverged { count: 3, .. }), "{err}");
    assert!(err.to_string().contains("critic loss"), "{err}");
    assert_eq!(learner.skipped_updates(), 3);
}

/// `n` random pairs in one episode, actions inside the default box [-1, 1].
fn tiny_demos(n: usize) -> cemd_proto::demos::Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let obs = (0..n * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
    let actions = (0..n * ACT).map(|_| rng.random_range(-0.9..0.9)).collect();
    cemd_proto::demos::Demonstrations::new(OBS, ACT, obs, actions, vec![n], None).unwrap()
}

#[test]
fn bc_drives_its_regression_loss_to_near_zero_on_a_tiny_set() {
    use crate::methods::expert::Selection;
    let cfg = LearnerConfig {
        variant: crate::Variant::Bc,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![8],
        bc: bc::BcConfig { batch_size: 8, ..Default::default() },
        ..LearnerConfig::default()
    };
    let mut learner = Learner::new(&cfg, OBS, ACT).unwrap();
    let demos = tiny_demos(8);
    learner.set_expert_demos(&demos.observations, &demos.actions).unwrap();
    let empty = ReplayBuffer::new(1, OBS, ACT);
    let err = learner.update(&empty).unwrap_err();
    assert!(err.to_string().contains("expert"), "{err}");
    learner
        .set_expert_transitions(ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap())
        .unwrap();
    // The BC error is the MSE of the policy on every pair, computed apart from the training loss.
    let before = learner.bc_error().unwrap().unwrap();
    let critic_before = to_host(&learner.critic.layers[0].weight).unwrap();
    for _ in 0..2000 {
        assert!(learner.update(&empty).unwrap());
    }
    let after = learner.bc_error().unwrap().unwrap();
    assert!(before > 0.1 && after < 1e-3, "BC error {before} -> {after}");
    assert_eq!(learner.num_updates(), 2000);
    assert_eq!(to_host(&learner.critic.layers[0].weight).unwrap(), critic_before, "no critic step");
    assert_eq!(learner.actor_opt.hyper.lr, 1e-3, "BC's own learning rate");
}

#[test]
fn sqil_and_adril_learners_update_from_replay_and_the_expert_transitions() {
    use crate::methods::expert::Selection;
    for variant in [crate::Variant::Sqil, crate::Variant::Adril, crate::Variant::AdrilBalanced] {
        let cfg = LearnerConfig {
            batch_size: B,
            actor_hidden: vec![6],
            critic_hidden: vec![6],
            policy_delay: 1,
            variant,
            ..LearnerConfig::default()
        };
        let mut learner = Learner::new(&cfg, OBS, ACT).unwrap();
        let replay = crate::bench::random_replay(100, OBS, ACT, 1).unwrap();
        let err = learner.update(&replay).unwrap_err();
        assert!(matches!(err, LearnerError::Method(_)), "{variant:?}: {err}");
        let demos = tiny_demos(20);
        let expert = ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap();
        learner.set_expert_transitions(expert).unwrap();
        for _ in 0..5 {
            assert!(learner.update(&replay).unwrap(), "{variant:?}");
        }
        assert!(all_finite(&state(&learner)), "{variant:?}");
        assert_eq!(learner.loss_weights().lambda_ub + learner.loss_weights().lambda_lb, 0.0);
    }
}

fn dac_learner() -> Learner {
    let cfg = LearnerConfig {
        batch_size: 3,
        actor_hidden: vec![6],
        critic_hidden: vec![6],
        policy_delay: 1,
        variant: crate::Variant::Dac,
        dac: crate::methods::dac::DacConfig { hidden: [8, 8], disc_batch: 4, ..Default::default() },
        ..LearnerConfig::default()
    };
    Learner::new(&cfg, OBS, ACT).unwrap()
}

#[test]
fn dac_targets_bootstrap_the_absorbing_state_with_action_zero_and_its_actor_skips_absorbing_rows() {
    let mut learner = dac_learner();
    assert_eq!(learner.net_obs_dim, OBS + 1);
    let o = OBS + 1;
    let absorbing = [0.0, 0.0, 0.0, 1.0];
    // Rows: a plain transition, a termination (next state absorbing), the absorbing loop.
    let obs = [[0.3, -0.2, 0.5, 0.0], [0.1, 0.4, -0.6, 0.0], absorbing];
    let next = [[0.2, -0.1, 0.4, 0.0], absorbing, absorbing];
    let actions = [[0.5, -0.5], [0.25, 0.1], [0.0, 0.0]];
    let mut batch = Batch { size: 3, ..Batch::default() };
    for j in 0..3 {
        batch.obs.extend_from_slice(&obs[j]);
        batch.obs_action.extend_from_slice(&obs[j]);
        batch.obs_action.extend_from_slice(&actions[j]);
        batch.next_obs.extend_from_slice(&next[j]);
    }
    batch.reward = vec![1.0, 2.0, -3.0];
    batch.r_ub = batch.reward.clone();
    batch.not_done = vec![1.0; 3];
    batch.next_absorbing = vec![false, true, true];
    batch.absorbing = vec![false, false, true];
    let targets = learner.targets(&batch).unwrap();
    // By hand: y = r + gamma min(Q1', Q2')(s_abs, 0) for both rows whose next state is absorbing.
    let sa = [absorbing.as_slice(), &[0.0, 0.0]].concat();
    let q = to_host(
        learner
            .critic_target
            .forward(&Tensor::from_slice(&sa, (1, o + ACT), &Device::Cpu).unwrap())
            .unwrap()
            .output(),
    )
    .unwrap();
    let bootstrap = 0.99 * q[0].min(q[1]);
    for (j, r) in [(1, 2.0), (2, -3.0)] {
        assert!(
            (targets.y_g[j] - (r + bootstrap)).abs() < 1e-5,
            "row {j}: {} vs {}",
            targets.y_g[j],
            r + bootstrap
        );
    }
    // The plain row's next action is the target policy's (not zero).
    assert!(learner.scratch.next_obs_action[o..o + ACT].iter().any(|&a| a != 0.0));

    // The actor's loss is that of the two real rows alone.
    let (only_real, _) = actor_gradients(
        &learner.actor,
        &learner.critic,
        &batch.obs[..2 * o],
        (o, ACT),
        &learner.ones,
        &mut Scratch::default(),
    )
    .unwrap();
    assert_eq!(learner.actor_step(&batch).unwrap().unwrap(), only_real);
}

#[test]
fn a_dac_policy_exports_without_the_indicator_and_its_learner_resumes_exactly() {
    use crate::methods::expert::Selection;
    let mut learner = dac_learner();
    let (net, _) = PolicyNet::from_safetensors(&learner.export_policy(1).unwrap()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..10 {
        let obs: Vec<f32> = (0..OBS).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut proto = [0.0; ACT];
        net.act(&obs, &mut proto).unwrap();
        let candle = learner.act(&obs).unwrap();
        for (c, p) in candle.iter().zip(&proto) {
            assert!((c - p).abs() < 1e-5, "{candle:?} vs {proto:?}");
        }
    }
    let demos = tiny_demos(30);
    learner
        .set_expert_transitions(ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap())
        .unwrap();
    let replay = crate::bench::random_replay(200, OBS, ACT, 2).unwrap();
    for _ in 0..3 {
        assert!(learner.update(&replay).unwrap());
    }
    let dir = tempfile::tempdir().unwrap();
    learner.save_checkpoint(dir.path()).unwrap();
    let mut resumed = Learner::load_checkpoint(dir.path()).unwrap();
    resumed
        .set_expert_transitions(ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap())
        .unwrap();
    for _ in 0..3 {
        learner.update(&replay).unwrap();
        resumed.update(&replay).unwrap();
    }
    assert_eq!(state(&learner), state(&resumed), "the resumed learner makes the same updates");
    let disc = |l: &Learner| -> Vec<Vec<f32>> {
        l.dac
            .as_ref()
            .unwrap()
            .disc
            .layers
            .iter()
            .flat_map(|(w, b)| [to_host(w).unwrap(), to_host(b).unwrap()])
            .collect()
    };
    assert_eq!(disc(&learner), disc(&resumed));
}

#[test]
fn candle_actor_equals_proto_forward() {
    let cfg = LearnerConfig { action_bounds: ActionBounds::Symmetric(2.0), ..LearnerConfig::default() };
    let learner = Learner::new(&cfg, 15, 3).unwrap();
    let bytes = learner.export_policy(7).unwrap();
    let (net, version) = PolicyNet::from_safetensors(&bytes).unwrap();
    assert_eq!(version, 7);
    assert_eq!(
        (net.spec().action_scale.clone(), net.spec().action_center.clone()),
        (vec![2.0; 3], vec![0.0; 3])
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..20 {
        let obs: Vec<f32> = (0..15).map(|_| rng.random_range(-3.0..3.0)).collect();
        let candle = learner.act(&obs).unwrap();
        let mut proto = [0.0; 3];
        net.act(&obs, &mut proto).unwrap();
        for (c, p) in candle.iter().zip(&proto) {
            assert!((c - p).abs() < 1e-5, "candle {candle:?} vs proto {proto:?}");
        }
    }
}

/// `ctrlrange="0 2"` and `"-3 1"`: a box no single bound describes.
fn offset_config() -> LearnerConfig {
    LearnerConfig {
        action_bounds: ActionBounds::PerDimension { low: vec![0.0, -3.0], high: vec![2.0, 1.0] },
        batch_size: 64,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..LearnerConfig::default()
    }
}

#[test]
fn an_offset_box_is_spanned_by_the_actor_and_exported_with_it() {
    let learner = Learner::new(&offset_config(), 4, 2).unwrap();
    let (net, _) = PolicyNet::from_safetensors(&learner.export_policy(1).unwrap()).unwrap();
    assert_eq!(
        (net.spec().action_center.clone(), net.spec().action_scale.clone()),
        (vec![1.0, -1.0], vec![1.0, 2.0])
    );
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..50 {
        let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-20.0..20.0)).collect();
        let candle = learner.act(&obs).unwrap();
        let mut proto = [0.0; 2];
        net.act(&obs, &mut proto).unwrap();
        assert!((0.0..=2.0).contains(&candle[0]) && (-3.0..=1.0).contains(&candle[1]), "{candle:?}");
        for (c, p) in candle.iter().zip(&proto) {
            assert!((c - p).abs() < 1e-5, "candle {candle:?} vs proto {proto:?}");
        }
    }
}

#[test]
fn target_smoothing_noise_scales_and_clamps_per_dimension() {
    // Noise far wider than the box: every smoothed target action is clamped, to its own
    // dimension's bounds.
    let cfg = LearnerConfig { policy_noise: 50.0, noise_clip: 50.0, ..offset_config() };
    let mut learner = Learner::new(&cfg, 4, 2).unwrap();
    assert_eq!(learner.target_noise, vec![(50.0, 50.0), (100.0, 100.0)], "std and clip times the half range");
    let replay = crate::bench::random_replay(500, 4, 2, 1).unwrap();
    learner.update(&replay).unwrap();
    let actions: Vec<&[f32]> = learner.scratch.next_obs_action.chunks_exact(6).map(|row| &row[4..]).collect();
    assert_eq!(actions.len(), 2 * 64, "the next and the n-step bootstrap observations (cemd4)");
    for (d, (low, high)) in [(0.0, 2.0), (-3.0, 1.0)].into_iter().enumerate() {
        assert!(actions.iter().all(|a| (low..=high).contains(&a[d])), "dimension {d}: {actions:?}");
        assert!(actions.iter().any(|a| a[d] == low) && actions.iter().any(|a| a[d] == high), "dimension {d}");
    }
}

#[test]
fn a_symmetric_box_computes_max_action_times_tanh_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let m = 0.4f32;
    let head = Activation::tanh_onto(&ActionBox::symmetric(m, ACT).unwrap());
    let bounded = MlpGroup::new(&mut rng, 1, &[OBS, 6, ACT], head).unwrap();
    let linear = MlpGroup { output: Activation::Identity, ..bounded.clone() };
    let x: Vec<f32> = (0..B * OBS).map(|_| rng.random_range(-3.0..3.0)).collect();
    let x = Tensor::from_slice(&x, (B, OBS), &Device::Cpu).unwrap();
    let cache = bounded.forward(&x).unwrap();
    let y = to_host(cache.output()).unwrap();
    let z = to_host(linear.forward(&x).unwrap().output()).unwrap();
    let td3: Vec<f32> = z.iter().map(|z| z.tanh() * m).collect();
    assert_eq!(y, td3);
    // The backward pass through the head: TD3's `m - y^2 / m`, exactly.
    let d_out: Vec<f32> = (0..B * ACT).map(|i| i as f32 * 0.25 - 1.0).collect();
    let d = Tensor::from_slice(&d_out, (1, B, ACT), &Device::Cpu).unwrap();
    d.inplace_op2(cache.output(), &crate::kernels::ActGrad(&bounded.output)).unwrap();
    let expected: Vec<f32> = d_out.iter().zip(&y).map(|(d, y)| d * (m - y * y / m)).collect();
    assert_eq!(to_host(&d).unwrap(), expected);
}
