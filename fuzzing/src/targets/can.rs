//! The CAN side: 16-byte frames as the emulated bus carries them (the same layout as
//! SocketCAN's `can_frame`), decoded by the Piper protocol and filed into an arm's
//! feedback state, as the driver does on every poll.

use firmware_host::can::Incoming;
use firmware_host::can::emulated::decode_datagram;
use firmware_host::driver::ArmFeedback;
use firmware_host::protocol::decode;

/// A stream of frames (16 bytes each) from a hostile bus.
pub fn feedback(data: &[u8]) {
    let mut arm = ArmFeedback::default();
    for (k, chunk) in data.chunks(16).enumerate() {
        let Some(Incoming::Data(frame)) = decode_datagram(chunk) else { continue };
        if let Ok(Some(message)) = decode(&frame) {
            arm.apply(&message, k as u64 * 1_000_000);
            // What the driver sends back out must itself decode.
            assert!(decode(&message.encode()).is_ok(), "{message:?} encodes to a frame that does not decode");
        }
    }
    let _ = (arm.efforts(), arm.reported_faults(), arm.all_enabled(), arm.not_enabled());
    let _ = arm.leader(data.len() as u64 * 1_000_000, 50_000_000);
}
