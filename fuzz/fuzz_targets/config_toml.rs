//! `cargo fuzz run config_toml --features heavy`: the TOML configs of `cemd up` and of each
//! component, decoded and checked as the launcher and the components do before they run.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(up) = toml::from_str::<cemd::config::UpConfig>(text) {
        if let Ok(env) = cemd_actor::envs::make(&up.env) {
            let resolved = up.for_task(env.spec());
            let _ = resolved.learner_config(env.spec().horizon).check();
            let _ = resolved.server_config(env.spec().horizon).map(|c| c.plausibility_rules().map(|_| ()));
            let _ = resolved.left_to_the_task(env.spec());
        }
    }
    if let Ok(actor) = toml::from_str::<cemd_actor::service::ActorConfig>(text) {
        let _ = actor.plausibility.validate();
    }
    if let Ok(server) = toml::from_str::<cemd_reward_server::service::ServerConfig>(text) {
        let _ = server.task_reward();
        let _ = server.plausibility_rules();
    }
    if let Ok(run) = toml::from_str::<cemd_learner::service::RunConfig>(text) {
        let _ = run.check();
    }
});
