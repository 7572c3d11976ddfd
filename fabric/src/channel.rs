//! Publishing and subscribing the way cemd needs it.
//!
//! Large payloads (weights, trajectory batches) are published with Block congestion control: under
//! Drop, one dropped fragment loses a whole message. Subscriber callbacks only move the bytes into an
//! unbounded queue, because a slow callback stalls zenoh's receive thread for every subscription.

use std::sync::mpsc;
use std::time::Duration;

use cemd_proto::wire::{encode, Message};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::FabricError;

/// A received payload with the key it arrived on.
#[derive(Debug, Clone)]
pub struct Delivery {
    pub key: String,
    pub payload: Vec<u8>,
}

/// A subscription whose deliveries are read from a queue, at the reader's pace.
pub struct Inbox {
    receiver: mpsc::Receiver<Delivery>,
    _subscriber: Subscriber<()>,
}

impl Inbox {
    pub fn subscribe(session: &Session, key: &str) -> Result<Self, FabricError> {
        let (sender, receiver) = mpsc::channel();
        let subscriber = session
            .declare_subscriber(key)
            .callback(move |sample| {
                let delivery = Delivery {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                };
                // A closed inbox means its reader is gone; nothing is left to tell.
                let _ = sender.send(delivery);
            })
            .wait()
            .map_err(|e| FabricError::Declare {
                what: "subscriber",
                key: key.into(),
                reason: e.to_string(),
            })?;
        Ok(Inbox { receiver, _subscriber: subscriber })
    }

    /// The next delivery, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Delivery> {
        self.receiver.recv_timeout(timeout).ok()
    }

    /// A delivery if one is queued.
    pub fn try_recv(&self) -> Option<Delivery> {
        self.receiver.try_recv().ok()
    }
}

/// A publisher for one key, with Block congestion control.
pub struct Outbox {
    key: String,
    publisher: Publisher<'static>,
}

impl Outbox {
    pub fn declare(session: &Session, key: &str) -> Result<Self, FabricError> {
        let publisher = session
            .declare_publisher(key.to_string())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| FabricError::Declare {
                what: "publisher",
                key: key.into(),
                reason: e.to_string(),
            })?;
        Ok(Outbox { key: key.to_string(), publisher })
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    pub fn put_bytes(&self, bytes: Vec<u8>) -> Result<(), FabricError> {
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| FabricError::Put { key: self.key.clone(), reason: e.to_string() })
    }

    pub fn put<M: Message>(&self, message: &M) -> Result<(), FabricError> {
        self.put_bytes(encode(message))
    }
}

/// Publishes one payload on `key` with Block congestion control, without declaring a publisher.
pub fn put_once(session: &Session, key: &str, bytes: Vec<u8>) -> Result<(), FabricError> {
    session
        .put(key.to_string(), bytes)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| FabricError::Put { key: key.into(), reason: e.to_string() })
}

/// Waits until at least `count` liveliness tokens match `key`; returns how many were seen.
pub fn wait_alive(
    session: &Session,
    key: &str,
    count: usize,
    timeout: Duration,
) -> Result<usize, FabricError> {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let replies =
            session.liveliness().get(key).timeout(Duration::from_millis(500)).wait().map_err(|e| {
                FabricError::Declare { what: "liveliness query", key: key.into(), reason: e.to_string() }
            })?;
        let mut seen = 0;
        while let Ok(reply) = replies.recv() {
            if reply.result().is_ok() {
                seen += 1;
            }
        }
        if seen >= count || std::time::Instant::now() >= deadline {
            return Ok(seen);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
