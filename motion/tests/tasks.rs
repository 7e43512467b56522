//! Task compilation: every subtask of the three scenes resolves and gets an arm that
//! reaches above its source and its target.

use motion::tasks::{compile, reaches_above};
use sim_twin::{ArmKind, Scene, Station, Twin};

#[test]
fn every_subtask_compiles_with_an_arm_that_reaches_both_ends() {
    let mut total = 0;
    for scene in ["s1", "s2", "s3"] {
        let twin = Twin::new(Scene::load(scene).unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap();
        let tasks = compile(&twin).unwrap();
        assert_eq!(tasks.len(), twin.scene().spec.tasks.len());
        for (t, spec) in tasks.iter().zip(&twin.scene().spec.tasks) {
            assert_eq!((t.id.as_str(), t.instruction.as_str()), (spec.id.as_str(), spec.instruction.as_str()));
            assert_eq!(twin.scene().spec.objects[t.source].name, spec.source);
            assert!(
                reaches_above(&twin, t.arm, t.source, 0.08) && reaches_above(&twin, t.arm, t.target, 0.10),
                "{}",
                t.id
            );
        }
        total += tasks.len();
    }
    assert_eq!(total, 14, "the paper's 14 subtasks");
}
