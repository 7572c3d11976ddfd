//! Harness of the integration tests in `tests/tests/`: the real binaries as processes, a Zenoh router
//! on a loopback port of the test's own, and helpers to publish and collect messages.
//!
//! The binaries are the ones `cargo test --workspace --release` builds beside the test executable.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cemd_fabric::{open_session, Inbox, ZenohArgs};
use zenoh::Session;

/// A workspace binary built next to this test (target/<profile>/<name>).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile> directory");
    let path = dir.join(name);
    assert!(path.exists(), "{} is not built: run `cargo test --workspace --release`", path.display());
    path
}

/// A free TCP port on 127.0.0.1 (bound, then released for the router).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0").local_addr().expect("local addr").port()
}

/// A Zenoh router of the test's own on `tcp/127.0.0.1:<port>`, multicast scouting off.
pub struct Router {
    pub session: Session,
    pub endpoint: String,
}

impl Router {
    pub fn start() -> Router {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let args =
            ZenohArgs { listen: vec![endpoint.clone()], mode: Some("router".into()), ..Default::default() };
        let session = open_session(&args).expect("router session");
        Router { session, endpoint }
    }

    /// The flags a child needs to join this router as a client.
    pub fn client_flags(&self) -> Vec<String> {
        ZenohArgs::client_of(&self.endpoint).to_flags()
    }

    pub fn subscribe(&self, key: &str) -> Inbox {
        Inbox::subscribe(&self.session, key).expect("subscribe")
    }

    /// Waits until a liveliness token matches `key`.
    pub fn await_alive(&self, key: &str, timeout: Duration) {
        let seen =
            cemd_fabric::channel::wait_alive(&self.session, key, 1, timeout).expect("liveliness query");
        assert!(seen >= 1, "no liveliness token on {key} within {timeout:?}");
    }
}

/// A child process killed when the test ends, whatever happens; its output is kept for failures.
pub struct Process {
    child: Child,
    pub log: PathBuf,
    _dir: tempfile::TempDir,
}

impl Process {
    pub fn start(program: &Path, args: &[String]) -> Process {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("output.log");
        let out = std::fs::File::create(&log).expect("log file");
        let child = Command::new(program)
            .args(args)
            .env("CEMD_NO_PROGRESS", "1")
            .stdin(Stdio::null())
            .stdout(out.try_clone().expect("log clone"))
            .stderr(out)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        Process { child, log, _dir: dir }
    }

    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits for the process to exit by itself; panics with its output past `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("process did not finish within {timeout:?}; output:\n{}", self.output());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Collects deliveries from `inbox` until `done` says so or `timeout` passes.
pub fn collect<T>(
    inbox: &Inbox,
    timeout: Duration,
    mut parse: impl FnMut(&[u8]) -> Option<T>,
    mut done: impl FnMut(&[T]) -> bool,
) -> Vec<T> {
    let deadline = Instant::now() + timeout;
    let mut items = Vec::new();
    while Instant::now() < deadline && !done(&items) {
        if let Some(d) = inbox.recv_timeout(Duration::from_millis(50)) {
            if let Some(item) = parse(&d.payload) {
                items.push(item);
            }
        }
    }
    items
}

/// A JSON metrics record, if the payload is one.
pub fn json(payload: &[u8]) -> Option<serde_json::Value> {
    serde_json::from_slice(payload).ok()
}
