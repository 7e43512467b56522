//! Lists the attempts of a task that a seed-0 collection rejects, with the stored program's
//! rejection and the final one (`kN` is what `trace_attempt` takes to trace one).
//!
//! `cargo run --release -p motion --example failed_attempts -- s3 S3-1 100`
use motion::demo::DemoGenerator;
use sim_twin::{ArmKind, Scene, Station};
use std::collections::BTreeMap;
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, scene, task, n] = args.as_slice() else {
        return Err("usage: failed_attempts SCENE TASK ATTEMPTS (e.g. s3 S3-1 100)".into());
    };
    let (scene, task, n) = (Scene::load(scene)?, task.clone(), n.parse::<u64>()?);
    let settings = control::LoopConfig::default().validate()?;
    let generator = DemoGenerator::new(scene, Station::new(ArmKind::Piper)?, settings)?;
    let index = generator.task_index(&task)?;
    let mut ok = 0;
    for k in 0..n {
        let seed = motion::demo::attempt_seed(0, &task, k);
        let a = generator.attempt(index, seed, &BTreeMap::new())?;
        match &a.outcome {
            Ok(_) => ok += 1,
            Err(e) => println!(
                "k{k}: repaired {} stored {:?} -> {e:?}",
                a.repaired,
                a.stored_rejection.as_ref().map(|r| r.detail.clone())
            ),
        }
    }
    println!("accepted {ok}/{n}");
    Ok(())
}
