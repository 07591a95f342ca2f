//! # groundenc-protocol: the link between the sensor-sync board and the host
//!
//! This crate is the single source of truth for every byte on the wire. Both ends use it:
//! the firmware without `std`, the host with the `std` feature.
//!
//! | direction | message | when |
//! |---|---|---|
//! | board → host | [`Hello`] | at boot and after `Start`: protocol version, [`SCHEMA_KEY`], board, clock rate |
//! | board → host | [`EncoderSample`] | at `Configure::encoder_rate_hz` |
//! | board → host | [`ImuSample`] | for every IMU message |
//! | board → host | [`GprTrace`] | for every trace, with the encoder count at its trigger |
//! | board → host | [`TimeSync`] | in answer to a [`Ping`] |
//! | board → host | [`Stats`] | once a second: frames sent, drops per stream, error counters |
//! | board → host | [`Ack`] / [`Nack`] | in answer to every command |
//! | host → board | [`Configure`], `Start`, `Stop`, [`Ping`] | |
//!
//! Every message travels in an [`Envelope`] with a per-stream sequence number
//! ([`SequenceTracker`] counts the losses), and one or more envelopes make a frame
//! ([`framing`]: postcard, CRC-32C, COBS, `0x00`).
#![cfg_attr(not(any(test, feature = "std")), no_std)]

#[cfg(feature = "std")]
pub mod budget;
pub mod framing;
pub mod messages;
pub mod sequence;

pub use framing::{
    encode_frame, Deframer, EncodeError, Frame, FrameBuilder, FrameError, MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN,
};
pub use messages::*;
pub use sequence::{SequenceEvent, SequenceTracker, StreamCounts};

/// Version of the protocol; bump it with every change that the schema key cannot see (a
/// change of framing or of a field's meaning).
pub const PROTOCOL_VERSION: u16 = 1;

/// A 64-bit hash of every message type in both directions (postcard-schema's FNV-1a key):
/// any change to a field, a type or an order changes it.
pub const SCHEMA_KEY: [u8; 8] = postcard_schema::key::Key::for_path::<(
    Envelope<BoardMessage>,
    Envelope<HostMessage>,
)>("groundenc/link")
.to_bytes();

/// Why the host will not talk to a board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Incompatible {
    /// The board speaks another protocol version.
    #[error("board speaks protocol version {board}, this host speaks {host}: flash firmware built from the same groundenc")]
    Version {
        /// The board's version.
        board: u16,
        /// Ours.
        host: u16,
    },
    /// Same version, different message types.
    #[error("board's schema key {board:02x?} differs from this host's {host:02x?}: the firmware and host were built from different protocol sources")]
    SchemaKey {
        /// The board's key.
        board: [u8; 8],
        /// Ours.
        host: [u8; 8],
    },
}

impl Hello {
    /// The `Hello` this build sends; `None` when a name is longer than the wire allows.
    pub fn for_this_build(board: &str, firmware_version: &str, clock_hz: u32) -> Option<Self> {
        Some(Self {
            protocol_version: PROTOCOL_VERSION,
            schema_key: SCHEMA_KEY,
            board: board.try_into().ok()?,
            firmware_version: firmware_version.try_into().ok()?,
            clock_hz,
        })
    }

    /// Checks that the board speaks this build's dialect.
    pub fn check_compatible(&self) -> Result<(), Incompatible> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(Incompatible::Version {
                board: self.protocol_version,
                host: PROTOCOL_VERSION,
            });
        }
        if self.schema_key != SCHEMA_KEY {
            return Err(Incompatible::SchemaKey {
                board: self.schema_key,
                host: SCHEMA_KEY,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hello_from_this_build_is_compatible_and_others_are_refused() {
        let hello = Hello::for_this_build("qemu-mps2-an386", "0.1.0", 25_000_000).unwrap();
        assert_eq!(hello.check_compatible(), Ok(()));
        let mut old = hello.clone();
        old.protocol_version = 0;
        assert!(matches!(
            old.check_compatible(),
            Err(Incompatible::Version { board: 0, .. })
        ));
        let mut other = hello;
        other.schema_key[0] ^= 1;
        assert!(matches!(
            other.check_compatible(),
            Err(Incompatible::SchemaKey { .. })
        ));
    }

    #[test]
    fn names_longer_than_the_wire_allows_are_refused() {
        assert!(Hello::for_this_build(&"x".repeat(MAX_BOARD_NAME_LEN + 1), "0.1.0", 1).is_none());
    }
}
