//! Harness of the integration tests in `tests/tests/`: the real binaries as processes, a Zenoh router
//! on a loopback port of the test's own, and helpers to publish and collect messages.
//!
//! The binaries are the ones `cargo test --workspace --release` builds beside the test executable.

pub mod readme;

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
        Process::start_with_env(program, args, &[])
    }

    /// [`Process::start`] with extra environment variables (e.g. `RUST_LOG`).
    pub fn start_with_env(program: &Path, args: &[String], env: &[(&str, &str)]) -> Process {
        Process::spawn(Command::new(program).args(args).envs(env.iter().copied()), program)
    }

    /// [`Process::start`] in the working directory `cwd` (as a user runs it from the repository root).
    pub fn start_in(cwd: &Path, program: &Path, args: &[String]) -> Process {
        Process::spawn(Command::new(program).args(args).current_dir(cwd), program)
    }

    fn spawn(command: &mut Command, program: &Path) -> Process {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("output.log");
        let out = std::fs::File::create(&log).expect("log file");
        let child = command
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

    /// Kills the process with SIGKILL (no cleanup runs) and reaps it.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `cemd router` as a process of the test's own on `tcp/127.0.0.1:<port>`, started again on the
/// same endpoint by [`RouterProcess::restart`].
pub struct RouterProcess {
    pub endpoint: String,
    process: Process,
}

impl RouterProcess {
    pub fn start() -> RouterProcess {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let process = Self::spawn(&endpoint);
        RouterProcess { endpoint, process }
    }

    fn spawn(endpoint: &str) -> Process {
        let mut process =
            Process::start(&binary("cemd"), &["router".into(), "--listen".into(), endpoint.to_string()]);
        let deadline = Instant::now() + Duration::from_secs(60);
        while !process.output().contains("listening on") {
            assert!(process.is_running(), "cemd router exited:\n{}", process.output());
            assert!(Instant::now() < deadline, "cemd router did not start:\n{}", process.output());
            std::thread::sleep(Duration::from_millis(50));
        }
        process
    }

    /// Kills the router with SIGKILL.
    pub fn kill9(&mut self) {
        self.process.kill9();
    }

    /// Starts a new router on the same endpoint (after [`RouterProcess::kill9`]).
    pub fn restart(&mut self) {
        self.process = Self::spawn(&self.endpoint);
    }

    /// A client session of the test on this router.
    pub fn client(&self) -> Session {
        open_session(&ZenohArgs::client_of(&self.endpoint)).expect("client session")
    }
}

/// The pid of the running `cemd component` whose command line names `needle` (its config file).
pub fn component_pid(needle: &str) -> Option<i32> {
    for entry in std::fs::read_dir("/proc").ok()? {
        let path = entry.ok()?.path();
        let Ok(cmdline) = std::fs::read(path.join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        if cmdline.contains(" component ") && cmdline.contains(needle) {
            return path.file_name()?.to_str()?.parse().ok();
        }
    }
    None
}

/// The pid of the running component whose config file is `config`, once it is not `previous`: a
/// restarted one takes a moment to come back. Panics if `up` ends or `secs` pass first.
pub fn restarted_component(config: &Path, previous: Option<i32>, up: &mut Process, secs: u64) -> i32 {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some(pid) = component_pid(&config.display().to_string()).filter(|p| Some(*p) != previous) {
            return pid;
        }
        assert!(up.is_running(), "cemd up ended early:\n{}", up.output());
        assert!(Instant::now() < deadline, "{} did not come back:\n{}", config.display(), up.output());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A run directory's `summary.json`.
pub fn read_summary(run_dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap()
}

/// Kills `pid` with SIGKILL.
pub fn kill9(pid: i32) {
    let status = Command::new("kill").args(["-s", "KILL", &pid.to_string()]).status().expect("kill");
    assert!(status.success(), "kill -s KILL {pid} failed");
}

/// The values of `column` in a run directory's `metrics.csv`, rows where it is empty skipped
/// (empty before the first row, or when the file has no such column).
pub fn metrics_column(run_dir: &Path, column: &str) -> Vec<f64> {
    let Ok(csv) = std::fs::read_to_string(run_dir.join("metrics.csv")) else { return Vec::new() };
    let mut lines = csv.lines();
    let Some(header) = lines.next() else { return Vec::new() };
    let Some(col) = header.split(',').position(|h| h == column) else { return Vec::new() };
    lines.filter_map(|l| l.split(',').nth(col)?.parse::<f64>().ok()).collect()
}

/// The `env_steps` column of a run directory's `metrics.csv` (empty before its first row).
pub fn logged_steps(run_dir: &Path) -> Vec<u64> {
    metrics_column(run_dir, "env_steps").into_iter().map(|v| v as u64).collect()
}

/// Waits until `metrics.csv` has a row at `steps` env steps or more; panics with the launcher's
/// output if `up` ends first or 240 s pass.
pub fn wait_for_steps(run_dir: &Path, steps: u64, up: &mut Process) {
    let deadline = Instant::now() + Duration::from_secs(240);
    while logged_steps(run_dir).last().is_none_or(|&s| s < steps) {
        assert!(up.is_running(), "cemd up ended early:\n{}", up.output());
        assert!(Instant::now() < deadline, "no row at {steps} env steps:\n{}", up.output());
        std::thread::sleep(Duration::from_millis(100));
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

/// Deterministic pseudo-random numbers in [-1, 1) (the tests need no RNG crate).
pub fn noise(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// A synthetic transition batch of actor 0's `episode`: `steps` steps from `first`, noise values
/// seeded by the episode and step, ending the episode (truncated) when `last`.
pub fn synthetic_batch(
    run: &str,
    dims: (usize, usize),
    episode: u64,
    first: u32,
    steps: usize,
    last: bool,
) -> cemd_proto::messages::TransitionBatch {
    let (obs, act) = dims;
    let seed = episode * 1000 + first as u64;
    cemd_proto::messages::TransitionBatch {
        run: run.into(),
        stream: cemd_proto::messages::StreamId { actor: 0, incarnation: 1, episode },
        first_step: first,
        policy_version: 0,
        obs_dim: obs as u32,
        act_dim: act as u32,
        observations: noise(seed, steps * obs),
        actions: noise(seed + 1, steps * act),
        next_observations: noise(seed + 2, steps * obs),
        env_rewards: vec![1.0; steps],
        terminated: false,
        truncated: last,
    }
}

/// Seeded mutations of real encoded bytes, what a coverage-guided fuzzer tries first: bit flips,
/// boundary values over bytes and words, truncations, deletions, insertions, duplicated ranges
/// and splices with another input. The garbage tests (`tests/garbage.rs`) run every decoder on
/// thousands of them, without `cargo fuzz`.
pub struct Mutator {
    state: u64,
}

impl Mutator {
    pub fn new(seed: u64) -> Mutator {
        Mutator { state: seed ^ 0x9E37_79B9_7F4A_7C15 }
    }

    /// splitmix64.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    /// One to four mutations of `input`; `other` is spliced in by some.
    pub fn mutate(&mut self, input: &[u8], other: &[u8]) -> Vec<u8> {
        const BYTES: [u8; 10] = [0, 1, 0x7f, 0x80, 0xff, 0xfa, 0xfb, 0xfc, 0xfd, 0xfe];
        const WORDS: [u64; 9] = [
            0,
            1,
            u32::MAX as u64,
            0x7fff_ffff,
            0x8000_0000,
            u64::MAX,
            0x7f80_0000,           // f32 infinity
            0x7fc0_0000,           // f32 NaN
            0x7f7f_ffff_7f7f_ffff, // f32::MAX twice
        ];
        let mut out = input.to_vec();
        for _ in 0..1 + self.below(4) {
            let len = out.len();
            match self.below(9) {
                0 if len > 0 => {
                    let i = self.below(len);
                    out[i] ^= 1 << self.below(8);
                }
                1 if len > 0 => {
                    let i = self.below(len);
                    out[i] = self.next_u64() as u8;
                }
                2 if len > 0 => {
                    let i = self.below(len);
                    out[i] = BYTES[self.below(BYTES.len())];
                }
                3 if len >= 8 => {
                    let i = self.below(len - 7);
                    let w = WORDS[self.below(WORDS.len())].to_le_bytes();
                    let n = if self.below(2) == 0 { 4 } else { 8 };
                    out[i..i + n].copy_from_slice(&w[..n]);
                }
                4 => out.truncate(self.below(len + 1)),
                5 if len > 0 => {
                    let i = self.below(len);
                    let n = 1 + self.below((len - i).min(64));
                    out.drain(i..i + n);
                }
                6 => {
                    let i = self.below(len + 1);
                    let n = 1 + self.below(16);
                    let bytes: Vec<u8> = (0..n).map(|_| self.next_u64() as u8).collect();
                    out.splice(i..i, bytes);
                }
                7 if len > 0 => {
                    let i = self.below(len);
                    let n = 1 + self.below((len - i).min(256));
                    let chunk = out[i..i + n].to_vec();
                    let at = self.below(len + 1);
                    out.splice(at..at, chunk);
                }
                8 if !other.is_empty() => {
                    let keep = self.below(len + 1);
                    let from = self.below(other.len());
                    out.truncate(keep);
                    out.extend_from_slice(&other[from..]);
                }
                _ => {}
            }
        }
        out
    }
}

/// What [`fuzz`] saw: inputs accepted, and refusals by their error's first words.
#[derive(Debug, Default)]
pub struct FuzzTally {
    pub accepted: usize,
    pub refused: std::collections::BTreeMap<String, usize>,
}

/// Runs `check` on every seed and on `iterations` mutations of them. A panic fails the test with
/// the input in hex (and writes it beside the test executable, `garbage-<name>.bin`, to reproduce); refusals must be
/// errors whose message says something.
pub fn fuzz<E: std::fmt::Display>(
    name: &str,
    seeds: &[Vec<u8>],
    iterations: usize,
    seed: u64,
    check: impl Fn(&[u8]) -> Result<(), E>,
) -> FuzzTally {
    assert!(!seeds.is_empty());
    let mut rng = Mutator::new(seed);
    let mut tally = FuzzTally::default();
    let inputs = seeds.iter().cloned().chain((0..iterations).map(|_| {
        let a = &seeds[rng.below(seeds.len())];
        let b = &seeds[rng.below(seeds.len())];
        rng.mutate(a, b)
    }));
    for input in inputs.collect::<Vec<_>>() {
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(&input))) {
            Ok(Ok(())) => tally.accepted += 1,
            Ok(Err(e)) => {
                let message = e.to_string();
                assert!(!message.trim().is_empty(), "{name}: a refusal with an empty message");
                let head: String = message.split_whitespace().take(4).collect::<Vec<_>>().join(" ");
                *tally.refused.entry(head).or_default() += 1;
            }
            Err(_) => {
                let exe = std::env::current_exe().expect("test executable path");
                let path = exe.with_file_name(format!("garbage-{name}.bin"));
                let _ = std::fs::write(&path, &input);
                let hex: String = input.iter().map(|b| format!("{b:02x}")).collect();
                panic!(
                    "{name}: the decoder panicked on {} bytes (saved to {}): {hex}",
                    input.len(),
                    path.display()
                );
            }
        }
    }
    tally
}
