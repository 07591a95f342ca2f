//! Any bytes, in any chunking, through the deframer and both decoders: no panic, and every
//! message that decodes re-encodes to bytes that decode to the same bytes again.
//!
//! The first byte picks the chunk size; its top bit says "frame the rest as a payload" with
//! the `cobs` and `crc` crates (an independent implementation), so that the decoders see
//! arbitrary payloads that pass the CRC, and the deframer is checked against that reference.
#![no_main]

use groundenc_protocol::{BoardMessage, Deframer, Envelope, FrameBuilder, HostMessage, MAX_FRAME_LEN};
use libfuzzer_sys::fuzz_target;

fn reencodes<T: serde::Serialize + serde::de::DeserializeOwned>(message: &T) {
    let mut once = [0u8; MAX_FRAME_LEN];
    let mut frame = FrameBuilder::new();
    frame.push(message).expect("a decoded message fits a frame");
    let n = frame.finish(&mut once).expect("buffer is large enough");
    let mut deframer: Deframer = Deframer::new();
    let (event, rest) = deframer.feed(&once[..n]);
    assert!(rest.is_empty());
    let frame = event.expect("a whole frame").expect("a good frame");
    let again: Vec<T> = frame.messages().collect::<Result<_, _>>().expect("decodes");
    assert_eq!(again.len(), 1);
    let mut twice = [0u8; MAX_FRAME_LEN];
    let mut frame = FrameBuilder::new();
    frame.push(&again[0]).expect("fits");
    let m = frame.finish(&mut twice).expect("fits");
    assert_eq!(&once[..n], &twice[..m]);
}

/// The reference framing: COBS(payload ‖ CRC-32C little-endian) ‖ 0x00.
fn reference_frame(payload: &[u8]) -> Vec<u8> {
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(payload);
    let mut raw = payload.to_vec();
    raw.extend_from_slice(&crc.to_le_bytes());
    let mut wire = cobs::encode_vec(&raw);
    wire.push(0);
    wire
}

fuzz_target!(|data: &[u8]| {
    let Some((&first, data)) = data.split_first() else { return };
    let chunk = usize::from(first & 0x7F).max(1);
    let framed;
    let data = if first & 0x80 != 0 {
        framed = reference_frame(data);
        let mut deframer: Deframer = Deframer::new();
        let (event, rest) = deframer.feed(&framed);
        match event {
            Some(Ok(frame)) => {
                assert!(rest.is_empty());
                assert_eq!(frame.payload(), data);
            }
            // Oversize is reported as soon as the buffer fills, before the delimiter.
            Some(Err(e)) => assert!(
                data.len() > groundenc_protocol::MAX_PAYLOAD_LEN,
                "reference frame refused: {e}"
            ),
            None => panic!("a delimited frame gave no event"),
        }
        &framed[..]
    } else {
        data
    };
    let mut deframer: Deframer = Deframer::new();
    for piece in data.chunks(chunk) {
        let mut rest = piece;
        while !rest.is_empty() {
            let (event, remaining) = deframer.feed(rest);
            assert!(remaining.len() < rest.len(), "feed always consumes");
            rest = remaining;
            let Some(Ok(frame)) = event else { continue };
            for m in frame.messages::<Envelope<BoardMessage>>().flatten() {
                reencodes(&m);
            }
            for m in frame.messages::<Envelope<HostMessage>>().flatten() {
                reencodes(&m);
            }
        }
    }
});
