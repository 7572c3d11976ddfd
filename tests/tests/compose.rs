//! The docker-compose cluster, secured, from outside: `deploy/compose/build.sh` builds the image
//! from the release binaries this test run built, `certs.sh` makes the certificates, and a short
//! run with 3 actors (30000 env steps, 29000 updates) must survive a killed actor container, an
//! actor killed inside its container and one cut off the network for 10 s, while the router refuses
//! what the access-control policy forbids. The run is long enough that the learner is still
//! training when the cut-off actor rejoins (about 40 s after its first update): an actor that
//! restarts after the learner is gone waits for it, so with a shorter run (12000 steps finished in
//! about 30 s on a quiet CI machine) the rejoined actor is never heard. Its settings beyond the
//! compose file's variables come through `CEMD_SET`, as a user's would. The cut-off actor rejoins
//! within seconds only because the compose file sets `net.ipv4.tcp_retries2=5`: with the kernel's
//! 15, the router's write to it stays blocked for up to 15 min and its session cannot be replaced
//! until then (this test failed that way in CI; the README's compose section says more).
//!
//! Without Docker (or debootstrap for the base image) the test says so and passes, except under
//! CI (`CI=true`, set by `.ci/run`, which installs debootstrap), where it fails.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use cemd_fabric::Inbox;
use cemd_proto::messages::{StreamId, TransitionBatch};
use cemd_proto::wire::decode;
use cemd_tests::{binary, free_port, json};
use zenoh::{Config, Wait};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Docker, docker-compose, and the means to build the base image (debootstrap, or the image built).
fn docker_available() -> bool {
    let ok = |cmd: &str, args: &[&str]| {
        Command::new(cmd).args(args).output().map(|o| o.status.success()).unwrap_or(false)
    };
    let base = ok("docker", &["image", "inspect", "cemd-base:bookworm"]) || ok("debootstrap", &["--version"]);
    ok("docker", &["info"]) && ok("docker-compose", &["version"]) && base
}

/// Runs a command, panicking with its output if it fails; its stdout.
fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// One compose project of the test's own (its own network, volume and port), taken down at the end.
struct Cluster {
    project: String,
    run: String,
    port: u16,
    certs: tempfile::TempDir,
    /// Set once `down` succeeded, so that `Drop` does not take it down again.
    taken_down: std::cell::Cell<bool>,
}

impl Cluster {
    fn compose(&self) -> Command {
        let dir = repo_root().join("deploy/compose");
        let mut c = Command::new("docker-compose");
        c.args(["-p", &self.project])
            .arg("-f")
            .arg(dir.join("docker-compose.yml"))
            .arg("-f")
            .arg(dir.join("docker-compose.secure.yml"))
            .env("CEMD_RUN", &self.run)
            .env("CEMD_ENV", "inverted-pendulum")
            .env("CEMD_STEPS", "30000")
            // Killed actors' open episodes dropped after 20 s, not 120. One update per env step:
            // at half that, a quiet machine finished the run before the cut-off actor was heard.
            .env("CEMD_SET", "rate.updates_per_insert=1.0 abandoned_after_s=20")
            .env("CEMD_PORT", self.port.to_string())
            .env("CEMD_CERTS", self.certs.path());
        c
    }

    fn containers(&self, service: &str) -> Vec<String> {
        run(self.compose().args(["ps", "-q", service])).lines().map(str::to_string).collect()
    }

    /// What a failed wait prints: every container's state and the last lines of its log.
    fn diagnosis(&self) -> String {
        let mut out = String::new();
        for service in ["router", "reward-server", "learner", "actor"] {
            for container in self.containers(service) {
                // The whole log, filtered: the router writes hundreds of access decisions (trace) a
                // second, so any fixed tail could hold nothing else.
                let logs = Command::new("docker").args(["logs", &container]).output();
                let text = logs
                    .map(|o| {
                        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
                    })
                    .unwrap_or_default();
                let lines: Vec<&str> = text.lines().filter(|l| !l.contains("TRACE")).collect();
                let text = lines[lines.len().saturating_sub(25)..].join("\n");
                out += &format!("== {service} {} {:?}\n{text}\n", &container[..12], state_of(&container));
            }
        }
        out
    }

    fn network(&self) -> String {
        format!("{}_cemd", self.project)
    }

    /// A client of the published router port with `role`'s host config from certs.sh.
    fn client_config(&self, file: &str) -> Config {
        let mut config = Config::from_file(self.certs.path().join(file)).unwrap();
        let endpoint = format!("[\"tls/localhost:{}\"]", self.port);
        config.insert_json5("connect/endpoints", &endpoint).unwrap();
        config.insert_json5("connect/timeout_ms", "5000").unwrap();
        config.insert_json5("connect/exit_on_failure", "true").unwrap();
        config
    }
}

impl Cluster {
    /// Takes the project down (containers, network, volume); what went wrong if it could not.
    fn down(&self) -> Result<(), String> {
        let out =
            self.compose().args(["down", "-v", "--timeout", "2"]).output().map_err(|e| e.to_string())?;
        let left = Command::new("docker")
            .args(["ps", "-aq", "--filter", &format!("label=com.docker.compose.project={}", self.project)])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            .unwrap_or_default();
        if out.status.success() && left.is_empty() {
            self.taken_down.set(true);
            Ok(())
        } else {
            Err(format!(
                "`docker-compose down` of {} left containers [{left}]: {}{}",
                self.project,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ))
        }
    }

    /// The router's log since `since` (a timestamp `docker logs --since` takes).
    fn router_log_since(&self, since: &str) -> String {
        let router = self.containers("router").remove(0);
        let out = Command::new("docker").args(["logs", "--since", since, &router]).output().unwrap();
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout)
    }
}

/// A panicking test still takes its cluster down (and says so when it cannot); a passing test
/// calls `down` itself and fails on what is left.
impl Drop for Cluster {
    fn drop(&mut self) {
        if self.taken_down.get() {
            return;
        }
        if let Err(e) = self.down() {
            eprintln!("{e}");
        }
    }
}

/// Now, as `docker logs --since` reads it (Unix seconds with a fraction).
fn docker_now() -> String {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap();
    format!("{}.{:09}", now.as_secs(), now.subsec_nanos())
}

/// Seconds since each actor was last seen, to one decimal.
fn ages(last: &std::collections::BTreeMap<u32, Instant>) -> Vec<(u32, String)> {
    last.iter().map(|(actor, t)| (*actor, format!("{:.1}", t.elapsed().as_secs_f64()))).collect()
}

fn state_of(container: &str) -> (String, i64) {
    let out = run(Command::new("docker").args([
        "inspect",
        "-f",
        "{{.State.Status}} {{.State.ExitCode}}",
        container,
    ]));
    let mut parts = out.split_whitespace();
    (parts.next().unwrap_or("").to_string(), parts.next().and_then(|c| c.parse().ok()).unwrap_or(-1))
}

#[derive(Default)]
struct Seen {
    /// When each actor's transitions, and any of its messages, were last seen.
    actors: std::collections::BTreeMap<u32, Instant>,
    heard: std::collections::BTreeMap<u32, Instant>,
    /// Each actor's newest progress record (paused, steps in flight, pace messages...): what a
    /// failed wait prints of an actor that went quiet.
    last_progress: std::collections::BTreeMap<u32, serde_json::Value>,
    updates: Vec<u64>,
    episodes_dropped: u64,
    /// The reward server's dropped episodes by actor id.
    dropped_by_actor: std::collections::BTreeMap<u32, u64>,
    policy_refused: u64,
    /// The step each open episode stream's next batch must start at (an actor runs several
    /// environments, so several of its streams are open at once).
    next_step: std::collections::BTreeMap<StreamId, u32>,
    /// Per actor: its newest incarnation, and the first episode of it whose step 0 the monitor saw
    /// (a later episode began after the monitor subscribed, so its start must be seen too).
    incarnation: std::collections::BTreeMap<u32, (u64, Option<u64>)>,
    broken: std::collections::BTreeSet<StreamId>,
    /// Episodes whose transitions the monitor saw broken (a gap in the steps, a start missed, or an
    /// episode left open by an incarnation that was restarted), by actor: what the reward server
    /// must drop, counted independently from the messages on the wire.
    broken_by_actor: std::collections::BTreeMap<u32, u64>,
}

impl Seen {
    /// Follows each episode stream step by step, counting the broken ones.
    fn follow(&mut self, batch: &TransitionBatch) {
        let stream = batch.stream;
        let newest = self.incarnation.entry(stream.actor).or_insert((stream.incarnation, None)).0;
        if stream.incarnation > newest {
            // Restarted: what the old incarnation left open never ends.
            self.incarnation.insert(stream.actor, (stream.incarnation, None));
            let left: Vec<StreamId> = self
                .next_step
                .keys()
                .filter(|s| s.actor == stream.actor && s.incarnation < stream.incarnation)
                .copied()
                .collect();
            left.into_iter().for_each(|s| self.mark_broken(s));
        }
        if self.broken.contains(&stream) {
            return;
        }
        let first_start = &mut self.incarnation.get_mut(&stream.actor).expect("entered above").1;
        let intact = match self.next_step.get(&stream) {
            Some(&next) => batch.first_step == next,
            None if batch.first_step == 0 => {
                first_start.get_or_insert(stream.episode);
                true
            }
            // An episode that began before the monitor subscribed is followed from here on.
            None => first_start.is_none_or(|first| stream.episode < first),
        };
        if !intact {
            self.mark_broken(stream);
        } else if batch.ends_episode() {
            self.next_step.remove(&stream);
        } else {
            self.next_step.insert(stream, batch.first_step + batch.steps() as u32);
        }
    }

    fn mark_broken(&mut self, stream: StreamId) {
        self.next_step.remove(&stream);
        self.broken.insert(stream);
        *self.broken_by_actor.entry(stream.actor).or_default() += 1;
    }

    fn absorb(&mut self, inbox: &Inbox) {
        while let Some(d) = inbox.try_recv() {
            if let Some(actor) = d.key.rsplit_once("/transitions/").and_then(|(_, id)| id.parse().ok()) {
                self.actors.insert(actor, Instant::now());
                if let Ok(batch) = decode::<TransitionBatch>(&d.payload) {
                    self.follow(&batch);
                }
                continue;
            }
            // An actor's metrics come every second even while the rate limiter holds it back.
            let metrics_of: Option<u32> =
                d.key.rsplit_once("/metrics/actor/").and_then(|(_, id)| id.parse().ok());
            if let Some(actor) = metrics_of {
                self.heard.insert(actor, Instant::now());
            }
            let Some(m) = json(&d.payload) else { continue };
            if d.key.contains("/metrics/learner/") {
                if let Some(u) = m.get("updates").and_then(|v| v.as_u64()) {
                    self.updates.push(u);
                }
            } else if d.key.contains("/metrics/reward-server/") {
                if let Some(n) = m.pointer("/streams/episodes_dropped").and_then(|v| v.as_u64()) {
                    self.episodes_dropped = self.episodes_dropped.max(n);
                }
                if let Some(by) = m.pointer("/streams/episodes_dropped_by_actor").and_then(|v| v.as_object())
                {
                    for (actor, n) in by {
                        if let (Ok(actor), Some(n)) = (actor.parse(), n.as_u64()) {
                            let seen = self.dropped_by_actor.entry(actor).or_default();
                            *seen = (*seen).max(n);
                        }
                    }
                }
            } else if let Some(actor) = metrics_of {
                let count = |k: &str| m.pointer(&format!("/policy_messages/{k}")).and_then(|v| v.as_u64());
                if let Some(n) = count("malformed").zip(count("implausible")).map(|(a, b)| a + b) {
                    self.policy_refused = self.policy_refused.max(n);
                }
                self.last_progress.insert(actor, m);
            }
        }
    }
}

#[test]
fn the_secured_compose_cluster_survives_a_killed_and_a_cut_off_actor_and_refuses_intruders() {
    if !docker_available() {
        assert!(
            std::env::var("CI").map(|v| v != "true").unwrap_or(true),
            "CI=true but Docker, docker-compose or debootstrap is unavailable"
        );
        eprintln!(
            "skipping: docker, docker-compose or debootstrap is unavailable (CI=true makes this a failure)"
        );
        return;
    }
    // Phases are timed on stderr: the test is one of CI's longest.
    let started = Instant::now();
    let phase = |what: &str| eprintln!("[{:>4} s] {what}", started.elapsed().as_secs());
    let root = repo_root();
    let bin_dir = binary("cemd").parent().unwrap().to_path_buf();
    run(Command::new(root.join("deploy/compose/build.sh"))
        .env("CEMD_SKIP_CARGO", "1")
        .env("CEMD_BIN_DIR", &bin_dir));
    let cluster = Cluster {
        // Unique across machines whose test processes get the same pid on every run (a fresh CI
        // container): a project name reused would find an earlier run's volume, whose finished run
        // the learner would resume and end at once.
        project: format!(
            "cemdtest{}t{}",
            std::process::id(),
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis()
                % 100_000_000
        ),
        run: "ct".into(),
        port: free_port(),
        certs: tempfile::tempdir().unwrap(),
        taken_down: Default::default(),
    };
    run(Command::new(root.join("deploy/compose/certs.sh")).arg(cluster.certs.path()));
    // Nothing of an earlier project of that name (its volume would hold a finished run).
    let _ = cluster.compose().args(["down", "-v", "--timeout", "2"]).output();
    phase("image built");
    run(cluster.compose().args(["up", "-d", "--scale", "actor=3"]));
    phase("cluster up");

    // A monitor from outside, through the published port.
    let deadline = Instant::now() + Duration::from_secs(60);
    let monitor = loop {
        match zenoh::open(cluster.client_config("monitor.json5")).wait() {
            Ok(s) => break s,
            Err(e) => assert!(Instant::now() < deadline, "the monitor could not connect: {e}"),
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    let inbox = Inbox::subscribe(&monitor, &format!("cemd/{}/**", cluster.run)).unwrap();
    let mut seen = Seen::default();
    let wait_for = |seen: &mut Seen, what: &str, secs: u64, done: &dyn Fn(&Seen) -> bool| {
        let deadline = Instant::now() + Duration::from_secs(secs);
        while !done(seen) {
            if Instant::now() > deadline {
                panic!(
                    "timed out waiting for {what}: transitions last seen from each actor (s ago) {:?}, \
                     its metrics last heard (s ago) {:?}, learner updates up to {:?}, episodes dropped \
                     by actor {:?}, seen broken on the wire by actor {:?}, each actor's newest progress \
                     record {:?}\n{}",
                    ages(&seen.actors),
                    ages(&seen.heard),
                    seen.updates.iter().max(),
                    seen.dropped_by_actor,
                    seen.broken_by_actor,
                    seen.last_progress,
                    cluster.diagnosis()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
            seen.absorb(&inbox);
        }
    };
    wait_for(&mut seen, "episodes from 3 actors and learner updates", 180, &|s| {
        s.actors.len() >= 3 && s.updates.iter().any(|&u| u > 0)
    });
    phase("3 actors stepping, the learner updating");

    // Kill one actor container (it stays down: Docker restarts no container it stopped itself);
    // kill -9 another's process inside (restart: on-failure brings it back); cut a third off the
    // network for 10 s, reconnected by a thread while the intruders try their luck, so that the
    // faults land early in the run however fast the machine trains.
    let actors = cluster.containers("actor");
    assert_eq!(actors.len(), 3, "{actors:?}");
    run(Command::new("docker").args(["kill", &actors[0]]));
    let kill_inside =
        r#"for p in /proc/[0-9]*; do grep -q '^cemd' $p/comm 2>/dev/null && kill -9 ${p#/proc/}; done; true"#;
    run(Command::new("docker").args(["exec", &actors[2], "bash", "-c", kill_inside]));
    let (restarted_id, killed_inside_at) = (cemd::node::actor_id_of_host(&actors[2][..12]), Instant::now());
    let cut = &actors[1];
    let cut_id = cemd::node::actor_id_of_host(&cut[..12]);
    run(Command::new("docker").args(["network", "disconnect", &cluster.network(), cut]));
    let reconnect = {
        let (network, cut) = (cluster.network(), cut.clone());
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(10));
            run(Command::new("docker").args(["network", "connect", &network, &cut]));
            Instant::now()
        })
    };
    phase("actors killed, one cut off");

    // Intruders, from outside: no certificate, a wrong password, the actor identity on the policy.
    let mut wrong = cluster.client_config("local/actor.json5");
    wrong.insert_json5("transport/auth/usrpwd/password", "\"wrong\"").unwrap();
    assert!(zenoh::open(wrong).wait().is_err(), "a wrong password connected");
    let mut no_cert = cluster.client_config("local/actor.json5");
    no_cert.insert_json5("transport/link/tls/connect_certificate", "\"/dev/null\"").unwrap();
    no_cert.insert_json5("transport/link/tls/connect_private_key", "\"/dev/null\"").unwrap();
    assert!(zenoh::open(no_cert).wait().is_err(), "a client without a valid certificate connected");
    let intruder =
        zenoh::open(cluster.client_config("local/actor.json5")).wait().expect("the actor identity connects");
    // The router logs each access decision at trace level, and Docker rotates a container's log
    // (10 MB x 3 here), so the denial is looked for now, not after the run: the intruder puts until
    // it is logged (its first puts may go nowhere while it learns who subscribes to the policy).
    let policy_key = format!("cemd/{}/policy", cluster.run);
    let denial = format!("unauthorized to Put (ingress) on {policy_key}");
    let since = docker_now();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !cluster.router_log_since(&since).contains(&denial) {
        assert!(
            Instant::now() < deadline,
            "the router logged no denial of the actor identity's policy put in 60 s of trying"
        );
        for _ in 0..10 {
            let _ = intruder.put(&policy_key, vec![0xA5u8; 64]).wait();
            std::thread::sleep(Duration::from_millis(50));
        }
        seen.absorb(&inbox);
    }
    phase("the router denied the intruder's policy puts");

    let back = reconnect.join().expect("the reconnecting thread");
    let learner = cluster.containers("learner").remove(0);
    let deadline = back + Duration::from_secs(120);
    while seen.heard.get(&cut_id).is_none_or(|&t| t <= back) {
        if Instant::now() > deadline {
            let logs = Command::new("docker").args(["logs", "--tail", "60", cut]).output().unwrap();
            panic!(
                "timed out waiting for the cut-off actor's messages after it rejoined; it is {:?}, the \
                 learner {:?}, heard {:?}\n{}{}",
                state_of(cut),
                state_of(&learner),
                seen.heard.keys().collect::<Vec<_>>(),
                String::from_utf8_lossy(&logs.stdout),
                String::from_utf8_lossy(&logs.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
        seen.absorb(&inbox);
    }
    phase("the cut-off actor heard again");
    // Whether the cut broke an episode depends on timing: an actor the rate limiter held back
    // sent nothing while cut off, and goes on with the next step of the same episode. So the monitor
    // follows the actors' steps on the wire, and every episode it saw broken must be dropped and
    // counted under the actor's id (at its gap, or once idle for 20 s, CEMD_SET's
    // `abandoned_after_s`, if the actor began a new one): the cut-off actor's, once its steps after
    // its return are seen, and the restarted actor's (killed inside its container, it left its
    // open episode behind), once its new incarnation's are.
    let settled = |s: &Seen, id: u32, since: Instant| {
        let broken = s.broken_by_actor.get(&id).copied().unwrap_or(0);
        let dropped = s.dropped_by_actor.get(&id).copied().unwrap_or(0);
        s.actors.get(&id).is_some_and(|&t| t > since) && dropped >= broken
    };
    wait_for(&mut seen, "the reward server to drop the broken episodes", 120, &|s| {
        settled(s, cut_id, back) && settled(s, restarted_id, killed_inside_at)
    });
    let counts = |id| {
        let count = |m: &std::collections::BTreeMap<u32, u64>| m.get(&id).copied().unwrap_or(0);
        format!(
            "{} seen broken on the wire, {} dropped",
            count(&seen.broken_by_actor),
            count(&seen.dropped_by_actor)
        )
    };
    phase(&format!(
        "broken episodes dropped: the cut-off actor's ({}), the restarted actor's ({})",
        counts(cut_id),
        counts(restarted_id)
    ));

    // The run completes: the learner exits 0 and its summary is in the volume. How long that takes
    // depends on the machine's load (a busy 2-core machine ran it at 31 updates/s), so the test
    // fails when the learner stops making progress, not at a fixed time.
    let (mut last_updates, mut progressed) = (0u64, Instant::now());
    loop {
        seen.absorb(&inbox);
        let updates = seen.updates.iter().copied().max().unwrap_or(0);
        if updates > last_updates {
            (last_updates, progressed) = (updates, Instant::now());
        }
        let (status, code) = state_of(&learner);
        if status == "exited" {
            assert_eq!(
                code,
                0,
                "the learner failed:\n{}",
                run(Command::new("docker").args(["logs", &learner]))
            );
            phase(&format!("the learner exited 0 after {last_updates} updates"));
            break;
        }
        assert!(
            progressed.elapsed() < Duration::from_secs(180),
            "the run did not finish: no learner progress for 180 s (at {last_updates} updates); learner {status}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let restarts = run(Command::new("docker").args(["inspect", "-f", "{{.RestartCount}}", &actors[2]]));
    assert!(restarts.trim().parse::<u32>().unwrap_or(0) >= 1, "the actor killed inside was not restarted");
    let summary = run(Command::new("docker").args([
        "cp",
        &format!("{learner}:/runs/{}/summary.json", cluster.run),
        "-",
    ]));
    assert!(summary.contains("env_steps"), "no summary.json in the run volume");

    // No actor received the intruder's policy bytes (the router refused them, above).
    assert_eq!(seen.policy_refused, 0, "an actor received (and refused) the intruder's policy bytes");
    assert!(seen.updates.windows(2).any(|w| w[1] > w[0]), "the learner's updates never advanced");
    phase("run finished");
    cluster.down().unwrap();
}
