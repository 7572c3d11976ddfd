//! `cemd router`: clients on its endpoint reach each other through it, as the README's "across
//! machines" section uses it.

use std::time::{Duration, Instant};

use cemd_fabric::{open_session, Inbox, Outbox, ZenohArgs};
use cemd_tests::{binary, free_port, Process};

#[test]
fn two_clients_of_cemd_router_exchange_messages() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut router = Process::start(&binary("cemd"), &["router".into(), "--listen".into(), endpoint.clone()]);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !router.output().contains("listening on") {
        assert!(router.is_running(), "cemd router exited:\n{}", router.output());
        assert!(Instant::now() < deadline, "cemd router did not start:\n{}", router.output());
        std::thread::sleep(Duration::from_millis(50));
    }
    let a = open_session(&ZenohArgs::client_of(&endpoint)).unwrap();
    let b = open_session(&ZenohArgs::client_of(&endpoint)).unwrap();
    let inbox = Inbox::subscribe(&b, "cemd/router-test/**").unwrap();
    let out = Outbox::declare(&a, "cemd/router-test/x").unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let received = loop {
        out.put_bytes(b"hello".to_vec()).unwrap();
        if let Some(d) = inbox.recv_timeout(Duration::from_millis(200)) {
            break d;
        }
        assert!(Instant::now() < deadline, "nothing crossed the router:\n{}", router.output());
    };
    assert_eq!(received.payload, b"hello");
    assert!(router.is_running());
}
