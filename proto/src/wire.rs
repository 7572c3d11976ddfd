//! The versioned binary envelope every cemd message travels in.
//!
//! Layout: `b"CEMD"`, format version (u16 little-endian), message kind (u8), then the message body in
//! bincode 2 (standard config). Decoding refuses, with a typed error, anything that is not exactly one
//! valid message of the expected kind and version: a receiver counts and drops what fails here.

use serde::{de::DeserializeOwned, Serialize};
use thiserror::Error;

/// Bumped on every incompatible change of any message. 2: rewarded batches carry the reward
/// server's expert-set fingerprint. 3: transition batches lose their `evaluation` flag (a rollout
/// is scored by the reward server's `score` queryable instead). 4: the fingerprint's `min_std`.
pub const FORMAT_VERSION: u16 = 4;
/// Largest encoded message accepted (weights of the largest policy are well under 1 MiB).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

const MAGIC: &[u8; 4] = b"CEMD";
const HEADER_LEN: usize = MAGIC.len() + 2 + 1;

/// Which message a payload claims to be, so a payload on the wrong key is refused, not misread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageKind {
    TransitionBatch = 1,
    RewardedBatch = 2,
    PolicyWeights = 3,
    Pace = 4,
}

#[derive(Debug, Error, PartialEq)]
pub enum DecodeError {
    #[error("message of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    TooShort { len: usize },
    #[error("message does not start with the cemd magic bytes")]
    BadMagic,
    #[error("message has format version {got}, this build speaks {expected}")]
    WrongVersion { got: u16, expected: u16 },
    #[error("message is of kind {got}, expected {expected:?}")]
    WrongKind { got: u8, expected: MessageKind },
    #[error("message of {len} bytes exceeds the {max}-byte limit")]
    Oversized { len: usize, max: usize },
    #[error("message body is truncated or malformed: {0}")]
    Malformed(String),
    #[error("message has {0} unexpected trailing bytes")]
    TrailingBytes(usize),
    #[error("message field `{field}` is invalid: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("message field `{field}` holds a non-finite number at index {index}")]
    NonFinite { field: &'static str, index: usize },
}

/// A message that can travel in the envelope. `validate` checks what bincode cannot: dimensions,
/// finiteness, ranges.
pub trait Message: Serialize + DeserializeOwned {
    const KIND: MessageKind;
    fn validate(&self) -> Result<(), DecodeError>;
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encodes a message into its envelope.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    let mut out = Vec::with_capacity(256);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.push(M::KIND as u8);
    // Serialising plain structs of numbers, strings and vectors into a Vec cannot fail.
    bincode::serde::encode_into_std_write(message, &mut out, config())
        .expect("encoding a cemd message into memory");
    out
}

/// Decodes and validates one message of kind `M`.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::Oversized { len: bytes.len(), max: MAX_MESSAGE_BYTES });
    }
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::TooShort { len: bytes.len() });
    }
    if &bytes[..4] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != FORMAT_VERSION {
        return Err(DecodeError::WrongVersion { got: version, expected: FORMAT_VERSION });
    }
    if bytes[6] != M::KIND as u8 {
        return Err(DecodeError::WrongKind { got: bytes[6], expected: M::KIND });
    }
    let body = &bytes[HEADER_LEN..];
    let (message, read): (M, usize) = bincode::serde::decode_from_slice(body, config())
        .map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if read != body.len() {
        return Err(DecodeError::TrailingBytes(body.len() - read));
    }
    message.validate()?;
    Ok(message)
}

/// Refuses NaN and infinities in a numeric field.
pub fn check_finite(field: &'static str, values: &[f32]) -> Result<(), DecodeError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(DecodeError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Refuses a field whose length is not `expected`.
pub fn check_len(field: &'static str, got: usize, expected: usize) -> Result<(), DecodeError> {
    if got == expected {
        Ok(())
    } else {
        Err(DecodeError::Invalid { field, reason: format!("has {got} values, expected {expected}") })
    }
}
