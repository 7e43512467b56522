//! The shared-memory transport with a real policy process: round trips, a policy that
//! starts late, dies and restarts, and one that hangs.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use policy_bridge::protocol::CAMERAS;
use policy_bridge::shm::ShmClient;
use policy_bridge::{BridgeError, Image, Observation};

fn policy(name: &str, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_embodirsi-policy"))
        .args(["--shm", name])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn name(tag: &str) -> String {
    format!("test-{tag}-{}", std::process::id())
}

fn obs(step: u64, side: usize) -> Observation {
    Observation {
        state: std::array::from_fn(|j| j as f32 * 0.01 + step as f32 * 1e-3),
        images: CAMERAS
            .iter()
            .map(|c| (c.to_string(), Image { height: side, width: side, rgb: vec![step as u8; side * side * 3] }))
            .collect(),
        prompt: "Put the carrot in the basket.".into(),
        advantage: Some(true),
        episode: 1,
        step,
        timestamp_ns: 0,
    }
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_chunk_round_trips_through_shared_memory_with_a_policy_process() {
    let n = name("rt");
    let _p = Kill(policy(&n, &[]));
    let mut c = ShmClient::connect(&n, Duration::from_secs(10)).unwrap();
    for step in 0..20 {
        for side in [224, 480] {
            let o = obs(step, side);
            let r = c.infer(&o).unwrap();
            assert_eq!((r.start_step, r.actions.len()), (step, 50));
            assert_eq!(r.actions[0], o.state);
        }
    }
}

#[test]
fn a_late_policy_is_waited_for_and_a_dead_one_is_an_error_until_it_restarts() {
    let n = name("life");
    // The client starts first; the policy process half a second later.
    let late = std::thread::spawn({
        let n = n.clone();
        move || {
            std::thread::sleep(Duration::from_millis(500));
            policy(&n, &["--die-at", "3"])
        }
    });
    let mut c = ShmClient::connect(&n, Duration::from_secs(10)).unwrap();
    let p = Kill(late.join().unwrap());
    c.timeout = Duration::from_millis(500);
    assert!(c.infer(&obs(0, 64)).is_ok());
    assert!(c.infer(&obs(1, 64)).is_ok());
    // The third request kills it (abort): an error, not a hang.
    let t0 = Instant::now();
    let e = c.infer(&obs(2, 64)).unwrap_err();
    assert!(matches!(e, BridgeError::Closed | BridgeError::Transport { .. }), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(2));
    drop(p);
    // A restarted policy (stale resources of the dead one cleaned up) is used again.
    let _p2 = Kill(policy(&n, &[]));
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match ShmClient::connect(&n, Duration::from_secs(2)).and_then(|mut c2| c2.infer(&obs(3, 64))) {
            Ok(r) => {
                assert_eq!(r.start_step, 3);
                break;
            }
            Err(e) if Instant::now() > deadline => panic!("the restarted policy did not answer: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

#[test]
fn a_hung_policy_times_out_and_a_missing_one_is_a_clear_error() {
    let n = name("hang");
    let _p = Kill(policy(&n, &["--hang-at", "2"]));
    let mut c = ShmClient::connect(&n, Duration::from_secs(10)).unwrap();
    c.timeout = Duration::from_millis(200);
    assert!(c.infer(&obs(0, 32)).is_ok());
    let e = c.infer(&obs(1, 32)).unwrap_err().to_string();
    assert!(e.contains("no reply within"), "{e}");
    let e = ShmClient::connect(&name("nobody"), Duration::from_millis(200)).err().unwrap().to_string();
    assert!(e.contains("no policy server"), "{e}");
}
