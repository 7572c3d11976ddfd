//! The learner's ends of the fabric: the batches it subscribes to, what it publishes (policy, pace,
//! metrics), the policy it serves to whoever asks, and the token that says it is listening.

use std::sync::{Arc, Mutex};

use cemd_fabric::{open_session, Inbox, Outbox, ZenohArgs};
use cemd_proto::keys::{Component, Keys};
use cemd_proto::messages::PolicyWeights;
use cemd_proto::wire::encode;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

use crate::{Learner, RewardSource};

/// Everything the learner declares on its session.
pub(super) struct Fabric {
    pub session: Session,
    /// Rewarded batches (a CEMD variant) or the actors' transitions (`carried`).
    pub inbox: Inbox,
    pub broadcast: Broadcast,
    pub pace: Outbox,
    pub metrics: Outbox,
    pub alive: LivelinessToken,
}

impl Fabric {
    /// Opens the session and declares the learner's keys; the liveliness token comes last.
    pub fn open(zenoh: &ZenohArgs, keys: &Keys, carried: RewardSource) -> anyhow::Result<Self> {
        let session = open_session(zenoh)?;
        let inbox = match carried {
            RewardSource::Emd => Inbox::subscribe(&session, &keys.all_rewarded())?,
            RewardSource::Env => Inbox::subscribe(&session, &keys.all_transitions())?,
        };
        let policy = Outbox::declare(&session, &keys.policy())?;
        let pace = Outbox::declare(&session, &keys.pace())?;
        let metrics = Outbox::declare(&session, &keys.metrics(Component::Learner, "0")?)?;
        let broadcast = Broadcast::serve(&session, keys, policy)?;
        // Declared after the subscriptions: whoever sees this token knows batches will reach us.
        let alive = session
            .liveliness()
            .declare_token(keys.alive(Component::Learner, "0")?)
            .wait()
            .map_err(anyhow::Error::msg)?;
        Ok(Fabric { session, inbox, broadcast, pace, metrics, alive })
    }
}

/// The policy's broadcast: published to the actors every `broadcast_every` updates, and the latest
/// one served to a late joiner, which fetches it instead of waiting for the next broadcast.
pub(super) struct Broadcast {
    _queryable: Queryable<()>,
    latest: Arc<Mutex<Option<Vec<u8>>>>,
    out: Outbox,
    run: String,
}

impl Broadcast {
    /// Publishes on `out` and answers queries of the policy key with the latest broadcast.
    fn serve(session: &Session, keys: &Keys, out: Outbox) -> anyhow::Result<Self> {
        let latest: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
        let served = latest.clone();
        let policy_key = keys.policy();
        let queryable = session
            .declare_queryable(keys.policy())
            .callback(move |query| {
                let latest = served.lock().map(|p| p.clone()).unwrap_or(None);
                if let Some(bytes) = latest {
                    let _ = query.reply(policy_key.clone(), bytes).wait();
                }
            })
            .wait()
            .map_err(anyhow::Error::msg)?;
        Ok(Broadcast { _queryable: queryable, latest, out, run: keys.run().to_string() })
    }

    /// Publishes the learner's policy as `version`, and serves it from now on.
    pub fn publish(&self, learner: &Learner, version: u64) -> anyhow::Result<()> {
        let message = PolicyWeights {
            run: self.run.clone(),
            version,
            learner_step: learner.num_updates(),
            safetensors: learner.export_policy(version)?,
        };
        let bytes = encode(&message);
        self.out.put_bytes(bytes.clone())?;
        if let Ok(mut slot) = self.latest.lock() {
            *slot = Some(bytes);
        }
        Ok(())
    }
}
