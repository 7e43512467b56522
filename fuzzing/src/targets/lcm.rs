//! LCM over UDP multicast: datagrams from any peer on the port, reassembled (short and
//! fragmented messages, several senders at once) and decoded as the three message types
//! the robot process reads or publishes.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};

use firmware_host::lcm::types::{CampaignTrialMsg, JointCommandMsg, OperatorEventMsg, RobotStateMsg};
use firmware_host::lcm::udpm::{MAX_PARTIALS, Reassembler};

/// Datagrams framed as `[sender byte][length u16 BE][bytes]`, fed in order.
pub fn reassembly(mut data: &[u8]) {
    let mut reassembler = Reassembler::default();
    while let [sender, hi, lo, rest @ ..] = data {
        let len = (usize::from(*hi) << 8 | usize::from(*lo)).min(rest.len());
        let (datagram, tail) = rest.split_at(len);
        data = tail;
        let from = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::new(10, 0, 0, *sender % 4), 7667));
        if let Some((_channel, payload)) = reassembler.feed(datagram, from) {
            decode_all(&payload);
        }
        assert!(reassembler.pending() <= MAX_PARTIALS, "{} partial messages held", reassembler.pending());
    }
    decode_all(data);
}

/// Every message type read from `payload`; what decodes re-encodes to the same bytes.
fn decode_all(payload: &[u8]) {
    if let Ok(m) = RobotStateMsg::decode(payload) {
        assert_eq!(RobotStateMsg::decode(&m.encode()).map(|m| m.encode()).ok(), Some(m.encode()));
    }
    if let Ok(m) = JointCommandMsg::decode(payload) {
        assert_eq!(JointCommandMsg::decode(&m.encode()).map(|m| m.encode()).ok(), Some(m.encode()));
    }
    if let Ok(m) = OperatorEventMsg::decode(payload) {
        assert_eq!(OperatorEventMsg::decode(&m.encode()).map(|m| m.encode()).ok(), Some(m.encode()));
    }
    if let Ok(m) = CampaignTrialMsg::decode(payload) {
        assert_eq!(CampaignTrialMsg::decode(&m.encode()).map(|m| m.encode()).ok(), Some(m.encode()));
    }
}
