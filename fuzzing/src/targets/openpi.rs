//! The openpi websocket protocol: msgpack-numpy frames as the policy server receives
//! them from any client (observations) and as the robot's client receives them from a
//! server (action chunks).

use policy_bridge::msgpack_numpy::{NdArray, pack, unpack};
use policy_bridge::openpi::{parse_reply, parse_request, request_value};

/// One msgpack-numpy frame: what unpacks packs back to the same value, and an array read
/// from it converts or errors.
pub fn msgpack_numpy(data: &[u8]) {
    let Ok(value) = unpack(data) else { return };
    let packed = pack(&value);
    let again = unpack(&packed).expect("what we pack unpacks");
    assert_eq!(pack(&again), packed, "msgpack does not round-trip");
    if let Ok(array) = NdArray::from_value(&value) {
        let _ = array.to_f32();
    }
}

/// One binary websocket message; the first byte picks the direction (even: a request to
/// the server, the path `serve_connection` takes; odd: a reply to the client).
pub fn messages(data: &[u8]) {
    let Some((direction, frame)) = data.split_first() else { return };
    let Ok(value) = unpack(frame) else { return };
    if direction % 2 == 0 {
        if let Ok(observation) = parse_request(&value) {
            let _ = observation.view();
            // The client's side of the same observation: resized and packed for a server.
            let _ = pack(&request_value(&observation, Some(8)));
        }
    } else if let Ok(reply) = parse_reply(&value, 0) {
        let _ = reply.validate();
    }
}
