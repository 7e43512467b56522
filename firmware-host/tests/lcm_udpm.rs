//! Our LCM UDP multicast transport against the official LCM library (python, from PyPI):
//! short and fragmented messages both ways. Runs inside a network namespace the test
//! creates (`unshare -rn`: a user and network namespace, so no root is needed where user namespaces are enabled; multicast routed on its loopback), never on a real network.

use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use firmware_host::lcm::types::{JointCommandMsg, RobotStateMsg};
use firmware_host::lcm::udpm::{DEFAULT_URL, LcmPublisher, LcmSubscriber, UdpmUrl};

mod common;

const TEST: &str = "our_udp_multicast_transport_talks_to_official_lcm";

#[test]
fn our_udp_multicast_transport_talks_to_official_lcm() {
    let venv = common::lcm_venv();
    if !common::inside_netns(TEST) {
        return;
    }
    // Inside the namespace.
    let gen_out = std::env::temp_dir().join(format!("fh-lcm-udpm-{}", std::process::id()));
    common::lcm_gen(&venv, &["robot_state_t", "joint_command_t"], &gen_out);
    let url = UdpmUrl::parse(DEFAULT_URL).unwrap();
    let mut sub = LcmSubscriber::new(&url, std::net::Ipv4Addr::LOCALHOST).unwrap();
    let mut peer = Command::new(venv.join("bin/python"))
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/lcm_udpm_peer.py"))
        .arg(&gen_out)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(peer.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    let mut publisher = LcmPublisher::new(&url, std::net::Ipv4Addr::LOCALHOST).unwrap();
    let state = RobotStateMsg {
        utime: 1,
        tick: 7,
        position: [0.1; 14],
        velocity: [0.0; 14],
        effort: [0.0; 14],
        command: [0.1; 14],
        source: 1,
        faults: 0,
        intervention: false,
        session: 1,
    };
    publisher.publish("EMBODIRSI_STATE", &state.encode()).unwrap();
    let big: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
    publisher.publish("BIG", &big).unwrap(); // 4 fragments
    let mut received = std::collections::HashMap::new();
    while received.len() < 2 {
        match sub.recv(Duration::from_secs(10)).unwrap() {
            Some((ch, data)) if ch == "EMBODIRSI_COMMAND" || ch == "BIG_BACK" => {
                received.insert(ch, data);
            }
            Some(_) => {} // our own messages, looped back
            None => panic!("nothing from the official LCM peer"),
        }
    }
    assert_eq!(lines.next().unwrap().unwrap(), "ok");
    let _ = peer.wait();
    let c = JointCommandMsg::decode(&received["EMBODIRSI_COMMAND"]).unwrap();
    assert_eq!((c.utime, c.position[13]), (5, 0.5));
    let back = &received["BIG_BACK"];
    assert!(back.len() == 150_000 && back.iter().enumerate().all(|(i, b)| *b == (i % 13) as u8));
    assert_eq!(sub.malformed, 0);
}

#[test]
fn lcm_urls_parse_and_bad_ones_say_why() {
    let u = UdpmUrl::parse("udpm://239.255.76.67:7667?ttl=1").unwrap();
    assert_eq!((u.port, u.ttl), (7667, 1));
    assert!(UdpmUrl::parse("udpm://10.0.0.1:7667").unwrap_err().contains("not a multicast"));
    assert!(UdpmUrl::parse("tcpq://x").unwrap_err().contains("udpm"));
    assert!(UdpmUrl::parse("udpm://239.255.76.67:7667?bogus=1").unwrap_err().contains("unknown option"));
}

proptest::proptest! {
    #[test]
    fn fuzzed_datagrams_and_messages_never_panic(
        head in proptest::prop_oneof![proptest::prelude::Just(0x4c43_3032u32), proptest::prelude::Just(0x4c43_3033u32), proptest::prelude::any::<u32>()],
        body in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200),
    ) {
        let mut sub = firmware_host::lcm::udpm::Reassembler::default();
        let mut d = head.to_be_bytes().to_vec();
        d.extend_from_slice(&body);
        let from = "127.0.0.1:1".parse().unwrap();
        let _ = sub.feed(&d, from);
        let _ = sub.feed(&body, from);
        let _ = RobotStateMsg::decode(&d);
        let _ = JointCommandMsg::decode(&body);
        let _ = firmware_host::lcm::types::OperatorEventMsg::decode(&d);
    }
}
