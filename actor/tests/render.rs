//! `render`: an episode drawn to a PNG strip and a GIF, with random actions or a policy file.

use cemd_actor::envs::make;
use cemd_actor::render::{self, RenderConfig, RenderError};
use cemd_proto::policy::{PolicyError, PolicyNet, PolicySpec};

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("cemd-render-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

/// A 5-2-1 network computing `tanh(k . obs)` (two ReLU units carry `+k.obs` and `-k.obs`): the
/// balance PD controller of `fast_tasks.rs` on `[x, vx, cos th, sin th, th_dot]`.
fn pd_policy() -> PolicyNet {
    let k = [0.05f32, 0.1, 0.0, 3.0, 0.3];
    let spec = PolicySpec { hidden: vec![2], ..PolicySpec::new(5, 1) };
    let hidden_weight: Vec<f32> = k.iter().flat_map(|&ki| [ki, -ki]).collect();
    let layers = vec![(hidden_weight, vec![0.0, 0.0]), (vec![1.0, -1.0], vec![0.0])];
    PolicyNet::from_layers(spec, layers).expect("a valid network")
}

#[test]
fn a_random_episode_becomes_a_png_strip_and_a_gif() {
    let mut env = make("pendulum-swingup").unwrap();
    let config = RenderConfig { max_steps: Some(60), ..Default::default() };
    let film = render::record(env.as_mut(), None, &config).unwrap();
    assert_eq!(film.steps, 60);
    assert_eq!(film.frames.len(), 31, "the reset frame and every second step");
    let png = scratch("swing.png");
    render::write_png_strip(&film, 8, &png).unwrap();
    let gif = render::gif_path(&png);
    render::write_gif(&film, &gif).unwrap();
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[..8], b"\x89PNG\r\n\x1a\n");
    let gif_bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&gif_bytes[..6], b"GIF89a");
    // Frames differ as the pole swings.
    assert_ne!(film.frames[0], film.frames[30]);
    std::fs::remove_file(png).unwrap();
    std::fs::remove_file(gif).unwrap();
}

#[test]
fn a_policy_file_drives_the_episode() {
    let bytes = pd_policy().to_safetensors(7);
    let (policy, version) = PolicyNet::from_safetensors(&bytes).unwrap();
    assert_eq!(version, 7);
    let config = RenderConfig { frame_every: 50, ..Default::default() };
    let mut env = make("inverted-pendulum").unwrap();
    let balanced = render::record(env.as_mut(), Some(&policy), &config).unwrap();
    assert_eq!(balanced.steps, 1000, "the PD policy balances the whole horizon");
    assert_eq!(balanced.episode_return, 1000.0);
    let random = render::record(env.as_mut(), None, &config).unwrap();
    assert!(random.steps < 1000, "random actions lose the pole");
}

#[test]
fn a_policy_of_the_wrong_shape_is_refused() {
    let spec = PolicySpec { hidden: vec![2], ..PolicySpec::new(3, 1) };
    let policy =
        PolicyNet::from_layers(spec, vec![(vec![0.0; 6], vec![0.0; 2]), (vec![0.0; 2], vec![0.0])]).unwrap();
    let mut env = make("inverted-pendulum").unwrap();
    let result = render::record(env.as_mut(), Some(&policy), &RenderConfig::default());
    assert!(matches!(
        result,
        Err(RenderError::Policy(PolicyError::DoesNotFit { obs: 5, policy_obs: 3, .. }))
    ));
}
