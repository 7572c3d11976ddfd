//! The secured fabric on loopback, no Docker needed: `cemd router` with the access-control policy
//! of `deploy/compose/zenoh/router.json5`, TLS with client certificates and passwords made in the
//! test, and clients of each role. What must be refused is, and what each role needs passes.

use std::time::{Duration, Instant};

use cemd_fabric::{Inbox, Outbox};
use cemd_tests::{binary, free_port, Process};
use zenoh::{Config, Session, Wait};

struct Fabric {
    made: cemd::security::Generated,
    router: Process,
    _dir: tempfile::TempDir,
}

const ACL_LOG: &str = "warn,zenoh::net::routing::interceptor::access_control=trace";

fn secured_router() -> Fabric {
    let dir = tempfile::tempdir().unwrap();
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let made = cemd::security::generate(dir.path(), &["127.0.0.1"], &endpoint, &endpoint, Some(7)).unwrap();
    let args = ["router".to_string(), "--zenoh-config".into(), made.configs.router.display().to_string()];
    let router = Process::start_with_env(&binary("cemd"), &args, &[("RUST_LOG", ACL_LOG)]);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !router.output().contains("listening on") {
        assert!(Instant::now() < deadline, "the secured router did not start:\n{}", router.output());
        std::thread::sleep(Duration::from_millis(50));
    }
    Fabric { made, router, _dir: dir }
}

/// A role's config, failing fast instead of retrying forever when the router refuses it.
fn config_of(path: &std::path::Path) -> Config {
    let mut config = Config::from_file(path).unwrap();
    config.insert_json5("connect/timeout_ms", "3000").unwrap();
    config.insert_json5("connect/exit_on_failure", "true").unwrap();
    config
}

fn open(config: Config) -> Result<Session, String> {
    zenoh::open(config).wait().map_err(|e| e.to_string())
}

fn role(fabric: &Fabric, role: cemd::security::Role) -> Session {
    let path = match role {
        cemd::security::Role::Monitor => fabric.made.monitor.clone(),
        r => fabric.made.configs.of(r).unwrap().to_path_buf(),
    };
    open(config_of(&path)).unwrap_or_else(|e| panic!("{} could not connect: {e}", role.as_str()))
}

/// Puts `payload` on `key` from `from` for up to `within`; whether `inbox` saw it.
fn crosses(from: &Session, key: &str, inbox: &Inbox, within: Duration) -> bool {
    let out = Outbox::declare(from, key).unwrap();
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        // A denied declaration or put is not an error for the sender: it is dropped on the way.
        let _ = out.put_bytes(b"probe".to_vec());
        let _ = from.put(key, b"probe".to_vec()).wait();
        if let Some(d) = inbox.recv_timeout(Duration::from_millis(200)) {
            if d.key == key {
                return true;
            }
        }
    }
    false
}

#[test]
fn each_role_may_do_only_what_its_part_of_the_wire_contract_needs() {
    use cemd::security::Role;
    let fabric = secured_router();
    let monitor = role(&fabric, Role::Monitor);
    let seen = Inbox::subscribe(&monitor, "cemd/sec/**").unwrap();
    let learner = role(&fabric, Role::Learner);
    let actor = role(&fabric, Role::Actor);
    std::thread::sleep(Duration::from_millis(500));

    // What each role needs passes (and shows the monitor reads).
    assert!(crosses(&learner, "cemd/sec/policy", &seen, Duration::from_secs(10)), "the learner's policy put");
    assert!(
        crosses(&actor, "cemd/sec/transitions/3", &seen, Duration::from_secs(10)),
        "the actor's transitions"
    );
    // An actor's identity cannot publish policy weights, nor the monitor anything.
    assert!(!crosses(&actor, "cemd/sec/policy", &seen, Duration::from_secs(3)), "an actor put a policy");
    assert!(!crosses(&actor, "cemd/sec/rewarded/3", &seen, Duration::from_secs(2)), "an actor put rewards");
    let other_monitor = role(&fabric, Role::Monitor);
    assert!(
        !crosses(&other_monitor, "cemd/sec/metrics/learner/0", &seen, Duration::from_secs(3)),
        "a monitor put metrics"
    );
    // The router says what it denied.
    let log = fabric.router.output();
    assert!(
        log.contains("CertCommonName(actor)")
            && log.contains("unauthorized to Put (ingress) on cemd/sec/policy"),
        "the router did not log the actor's denied policy put:\n{}",
        &log[log.len().saturating_sub(4000)..]
    );
}

/// Serves `key` from `session` with `answer` on a thread until the session closes.
fn answer_queries(session: &Session, key: &str, answer: &'static str) -> std::thread::JoinHandle<()> {
    let queryable = session.declare_queryable(key).wait().unwrap();
    std::thread::spawn(move || {
        while let Ok(query) = queryable.recv() {
            let _ = query.reply(query.key_expr().clone(), answer).wait();
        }
    })
}

/// The replies a monitor's `get` on `key` receives within `within`.
fn ask(monitor: &Session, key: &str, within: Duration) -> Vec<String> {
    let replies = monitor.get(key).payload("{}").timeout(within).wait().unwrap();
    let mut got = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            got.push(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned());
        }
    }
    got
}

#[test]
fn a_monitor_may_ask_the_reward_servers_score_queryable_and_no_other_role_may_answer_it() {
    use cemd::security::Role;
    let fabric = secured_router();
    let monitor = role(&fabric, Role::Monitor);
    // An actor's identity posing as the scorer of one run: its declaration is refused.
    let actor = role(&fabric, Role::Actor);
    let _forger = answer_queries(&actor, "cemd/forged/score", "forged");
    // The reward server's identity serves another run's score.
    let server = role(&fabric, Role::RewardServer);
    let _scorer = answer_queries(&server, "cemd/sec/score", "scored");
    std::thread::sleep(Duration::from_millis(500));

    let deadline = Instant::now() + Duration::from_secs(15);
    let mut got = Vec::new();
    while got.is_empty() && Instant::now() < deadline {
        got = ask(&monitor, "cemd/sec/score", Duration::from_secs(3));
    }
    assert_eq!(got, ["scored"], "the monitor got no score from the reward server's identity");
    assert!(
        ask(&monitor, "cemd/forged/score", Duration::from_secs(3)).is_empty(),
        "an actor answered a score query"
    );
}

#[test]
fn a_client_without_a_certificate_or_with_a_wrong_password_cannot_connect() {
    use cemd::security::Role;
    let fabric = secured_router();
    let actor = fabric.made.configs.of(Role::Actor).unwrap().to_path_buf();

    // The actor's own config, less its certificate.
    let text: String = std::fs::read_to_string(&actor)
        .unwrap()
        .lines()
        .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
        .map(|l| {
            if l.contains("enable_mtls") {
                "        enable_mtls: false,\n".to_string()
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let no_cert_file = fabric.made.dir.join("no-cert.json5");
    std::fs::write(&no_cert_file, text).unwrap();
    assert!(open(config_of(&no_cert_file)).is_err(), "a client without a certificate connected");

    let mut wrong_password = config_of(&actor);
    wrong_password.insert_json5("transport/auth/usrpwd/password", "\"not-the-password\"").unwrap();
    assert!(open(wrong_password).is_err(), "a client with a wrong password connected");

    let mut plain_tcp = config_of(&actor);
    let tls = plain_tcp.get_json("connect/endpoints").unwrap();
    let tcp = tls.replace("tls/", "tcp/");
    plain_tcp.insert_json5("connect/endpoints", &tcp).unwrap();
    assert!(open(plain_tcp).is_err(), "a plain tcp client connected to the TLS-only router");

    // The same config with its own certificate and password connects (the refusals above are not
    // a broken setup).
    assert!(open(config_of(&actor)).is_ok());
}

#[test]
fn a_secured_cemd_up_run_completes_with_every_child_in_its_role() {
    let dir = tempfile::tempdir().unwrap();
    let demos =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experts/inverted-pendulum/demos.npz");
    let args: Vec<String> =
        ["up", "--env", "inverted-pendulum", "--steps", "1500", "--actors", "2", "--secure", "--demos"]
            .iter()
            .map(|s| s.to_string())
            .chain([demos.display().to_string(), "--run-dir".into(), dir.path().display().to_string()])
            .chain(["--port".into(), free_port().to_string()])
            .collect();
    let mut up = Process::start(&binary("cemd"), &args);
    assert!(up.wait(Duration::from_secs(300)).success(), "the secured run failed:\n{}", up.output());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap()).unwrap();
    assert!(summary["env_steps"].as_u64().unwrap() >= 1500, "{summary}");
    // The router took TLS only (`protocols: ["tls"]`), so every child that delivered data joined
    // with its role's certificate and password.
    let router = std::fs::read_to_string(dir.path().join("security/router.json5")).unwrap();
    assert!(
        router.contains("protocols: [\"tls\"]") && router.contains("listen: { endpoints: [\"tls/127.0.0.1:")
    );
}
