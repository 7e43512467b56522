//! Our LCM types are what lcm-gen makes of `firmware-host/lcm/*.lcm`: the official
//! Python classes decode our bytes and we decode theirs (lcm from PyPI, which ships
//! lcm-gen, in its own virtual environment).

use std::path::{Path, PathBuf};
use std::process::Command;

use firmware_host::lcm::auth::OperatorKey;
use firmware_host::lcm::types::{
    CampaignTrialMsg, JointCommandMsg, LcmError, OperatorEventMsg, RobotStateMsg, Signature,
};

mod common;
use common::lcm_venv;

#[test]
fn lcm_gen_classes_decode_our_messages_and_we_decode_theirs() {
    let venv = lcm_venv();
    let dir = std::env::temp_dir().join(format!("fh-lcm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let types: Vec<PathBuf> = ["robot_state_t", "joint_command_t", "operator_event_t", "campaign_trial_t"]
        .iter()
        .map(|t| Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("lcm/{t}.lcm")))
        .collect();
    let gen_out = dir.join("gen");
    let status =
        Command::new(venv.join("bin/lcm-gen")).arg("-p").arg("--ppath").arg(&gen_out).args(&types).status().unwrap();
    assert!(status.success(), "lcm-gen failed");

    let mut position = [0.0; 14];
    position[13] = 0.25;
    let mut command = [0.0; 14];
    command[0] = -1.5;
    let state = RobotStateMsg {
        utime: 1_234_567,
        tick: 42,
        position,
        velocity: [0.5; 14],
        effort: [-0.1; 14],
        command,
        source: 3,
        faults: 5,
        intervention: true,
        session: 99_887_766,
    };
    std::fs::write(dir.join("robot_state.bin"), state.encode()).unwrap();
    let key = OperatorKey::from_bytes(b"0123456789abcdef0123456789abcdef").unwrap();
    let mut event = OperatorEventMsg {
        utime: 7,
        kind: 0,
        detail: "pedal down".into(),
        signature: Signature { session: 99_887_766, sequence: 3, sender: "pedal".into(), mac: [0; 32] },
    };
    event.signature.mac = key.sign("EMBODIRSI_OPERATOR", &event.encode_unsigned());
    std::fs::write(dir.join("operator_event.bin"), event.encode()).unwrap();
    let trial = CampaignTrialMsg {
        utime: 5,
        session: 99_887_766,
        campaign: "0a1b2c3d4e5f6071".into(),
        trial: 4,
        trials: 6,
        attempt: 2,
        scene: "s1_office".into(),
        task: "S1-2".into(),
        instruction: "Put the pen in the holder.".into(),
        task_trial: 1,
        reset_seed: -3,
        placement: "pen at x +0.100 m".into(),
        running: true,
        done: false,
    };
    std::fs::write(dir.join("campaign_trial.bin"), trial.encode()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/lcm_check.py");
    let out = Command::new(venv.join("bin/python")).arg(script).arg(&gen_out).arg(&dir).output().unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let theirs = std::fs::read(dir.join("joint_command_from_python.bin")).unwrap();
    let c = JointCommandMsg::decode(&theirs).unwrap();
    assert_eq!(c.utime, 99);
    assert!((c.position[13] - 1.3).abs() < 1e-12);
    // Python's HMAC over lcm-gen's encoding is the tag our gate verifies, and only on
    // the channel it was signed for.
    assert_eq!((c.signature.session, c.signature.sequence, c.signature.sender.as_str()), (99_887_766, 4, "bridge"));
    assert!(key.verifies("EMBODIRSI_COMMAND", &c.encode_unsigned(), &c.signature.mac));
    assert!(!key.verifies("EMBODIRSI_OPERATOR", &c.encode_unsigned(), &c.signature.mac));
    // Our own round trips, and a message of another type is refused by its fingerprint.
    assert_eq!(RobotStateMsg::decode(&state.encode()).unwrap(), state);
    assert_eq!(OperatorEventMsg::decode(&event.encode()).unwrap(), event);
    assert_eq!(CampaignTrialMsg::decode(&trial.encode()).unwrap(), trial);
    assert!(matches!(RobotStateMsg::decode(&theirs), Err(LcmError::Fingerprint { .. })));
    assert!(matches!(RobotStateMsg::decode(&state.encode()[..40]), Err(LcmError::Short(_))));
}
