//! Collaborative Error Correction in a monitored rollout: a policy that never moves
//! fails the task alone; under the monitor the stall is diagnosed, the gate accepts a
//! recovery, the correction is planned from where the arm is, with the object displaced
//! by its reset from where the stored program was made, and the task completes. In the
//! evaluation mode the same proposals are refused by the gates and nothing but the
//! policy ever commands the robot.

use anyhow::Result;
use control::{GateReason, GateVerdict, RunMode};
use motion::demo::DemoGenerator;
use policy_bridge::protocol::{ActionReply, Observation};
use record::{DataSource, EpisodeEventKind};
use rsi::eval::rollout::{ChunkSource, RolloutOptions, rollout};
use rsi::monitored::{MonitoredOptions, run_monitored};

/// Holds the joints where they are: the worst policy there is.
struct Still;

impl ChunkSource for Still {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        let hold: Vec<[f32; 14]> = vec![obs.state; 50];
        Ok(ActionReply { start_step: obs.step, actions: hold, infer_ms: 0.0, server_ms: None })
    }
}

fn generator() -> DemoGenerator {
    let scene = sim_twin::Scene::load("s1").unwrap();
    let settings = control::LoopConfig::default().validate().unwrap();
    DemoGenerator::for_task(scene, sim_twin::Station::new(Default::default()).unwrap(), settings, Some("S1-4")).unwrap()
}

fn options(mode: RunMode) -> MonitoredOptions {
    MonitoredOptions { rollout: RolloutOptions { image_size: 32, ..Default::default() }, mode, ..Default::default() }
}

#[test]
fn a_correction_completes_a_task_the_policy_alone_fails() {
    let g = generator();
    let index = g.task_index("S1-4").unwrap();
    let seed = motion::demo::attempt_seed(11, "S1-4", 0);
    let scene = sim_twin::Scene::load("s1").unwrap();
    let task = scene.spec.tasks.iter().find(|t| t.id == "S1-4").unwrap().clone();
    let station = sim_twin::Station::new(Default::default()).unwrap();
    let alone =
        rollout(&scene, &station, &task, seed, &mut Still, &RolloutOptions { image_size: 32, ..Default::default() })
            .unwrap();
    assert!(!alone.success, "the still policy cannot succeed alone");
    let twin = g.twin(seed, &Default::default()).unwrap();
    let moved = twin.reset_sample().groups.values().any(|o| o.dx.abs() + o.dy.abs() > 1e-3);
    assert!(moved, "the reset displaces the objects from the stored program's scene");

    let collect = MonitoredOptions { keep_replay: true, ..options(RunMode::SimCollection) };
    let ep = run_monitored(&g, index, seed, 0, &mut Still, &collect, None).unwrap();
    assert!(ep.record.success, "{:#?}", ep.events);
    assert_eq!(ep.data_source, DataSource::RolloutWithCorrection);
    assert!(ep.record.corrections_executed >= 1 && ep.record.recoveries_requested >= 1);
    assert!(ep.recovery_ticks > 0);
    // Request, execution and outcome are separate events, in that order.
    let first = |k: EpisodeEventKind| ep.events.iter().position(|e| e.kind == k).unwrap();
    let (request, correction, outcome) = (
        first(EpisodeEventKind::RecoveryRequest),
        first(EpisodeEventKind::Correction),
        first(EpisodeEventKind::Outcome),
    );
    assert!(request < correction && correction < outcome, "{:#?}", ep.events);
    assert!(ep.events[request].reason.contains("recover_accepted"), "{:?}", ep.events[request]);

    // The episode replays bit for bit from its command log (this is how retained
    // rollouts are rendered): every step starts from the recorded joint state and the
    // end state is the rollout's, or the replay is an error.
    let replay = ep.replay.as_ref().unwrap();
    let mut twin = g.twin(seed, &Default::default()).unwrap();
    let mut frames = 0;
    rsi::monitored::replay(&mut twin, replay, 2_000_000, &mut |_, _| {
        frames += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(frames, replay.records.len());
    // A tampered log is caught.
    let mut bad = replay.clone();
    bad.commands[100].0[0] += 0.1;
    let mut twin = g.twin(seed, &Default::default()).unwrap();
    assert!(rsi::monitored::replay(&mut twin, &bad, 2_000_000, &mut |_, _| Ok(())).is_err());
}

#[test]
fn in_evaluation_mode_the_gates_refuse_every_recovery() {
    let g = generator();
    let index = g.task_index("S1-4").unwrap();
    let seed = motion::demo::attempt_seed(11, "S1-4", 0);
    let ep = run_monitored(&g, index, seed, 0, &mut Still, &options(RunMode::Evaluation), None).unwrap();
    assert!(!ep.record.success);
    assert_eq!((ep.record.corrections_executed, ep.record.recoveries_requested, ep.recovery_ticks), (0, 0, 0));
    assert_eq!(ep.data_source, DataSource::Rollout);
    let refused = serde_json::to_string(&GateVerdict::Rejected(GateReason::NotPermittedInMode)).unwrap();
    let requests: Vec<_> = ep.events.iter().filter(|e| e.kind == EpisodeEventKind::RecoveryRequest).collect();
    assert!(!requests.is_empty(), "the monitor did propose recoveries");
    assert!(requests.iter().all(|e| e.reason.contains(&refused)), "{requests:#?}");
}

/// Remembers the prompts it is sent.
struct Prompts(Vec<(String, Option<bool>)>);

impl ChunkSource for Prompts {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        self.0.push((obs.prompt.clone(), obs.advantage));
        Still.chunk(obs)
    }
}

#[test]
fn evaluation_asks_for_the_positive_condition_and_can_say_it_in_the_prompt() {
    let scene = sim_twin::Scene::load("s1").unwrap();
    let task = scene.spec.tasks.iter().find(|t| t.id == "S1-4").unwrap().clone();
    let station = sim_twin::Station::new(Default::default()).unwrap();
    for text in [false, true] {
        let mut p = Prompts(Vec::new());
        let o = RolloutOptions { image_size: 16, max_seconds: 1.0, advantage_text: text, ..Default::default() };
        rollout(&scene, &station, &task, 3, &mut p, &o).unwrap();
        // 50 steps, one whole 50-step chunk.
        assert_eq!(p.0.len(), 1);
        for (prompt, z) in &p.0 {
            assert_eq!(*z, Some(true));
            let want =
                if text { format!("{} Advantage: positive", task.instruction) } else { task.instruction.clone() };
            assert_eq!(*prompt, want);
        }
    }
}

/// Holds the joints with chunks of a given length and counts its requests.
struct Short(usize, u64);

impl ChunkSource for Short {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        self.1 += 1;
        Ok(ActionReply { start_step: obs.step, actions: vec![obs.state; self.0], infer_ms: 0.0, server_ms: None })
    }
}

#[test]
fn a_rollout_asks_again_when_its_chunk_is_spent_or_after_replan_steps() {
    let scene = sim_twin::Scene::load("s1").unwrap();
    let task = scene.spec.tasks.iter().find(|t| t.id == "S1-4").unwrap().clone();
    let station = sim_twin::Station::new(Default::default()).unwrap();
    // 2 s = 100 policy steps.
    for (len, replan, want) in
        [(50, None, 2), (10, None, 10), (50, Some(25), 4), (10, Some(25), 10), (50, Some(1), 100)]
    {
        let mut p = Short(len, 0);
        let o = RolloutOptions { image_size: 16, max_seconds: 2.0, replan_steps: replan, ..Default::default() };
        let outcome = rollout(&scene, &station, &task, 3, &mut p, &o).unwrap();
        assert_eq!((p.1, outcome.requests), (want, want), "chunk {len}, replan {replan:?}");
    }
    // Temporal ensembling changes what is executed, not when the policy is asked; an
    // invalid decay is refused before the episode runs.
    let mut p = Short(50, 0);
    let o = RolloutOptions {
        image_size: 16,
        max_seconds: 2.0,
        replan_steps: Some(10),
        temporal_ensemble: Some(0.01),
        ..Default::default()
    };
    assert_eq!(rollout(&scene, &station, &task, 3, &mut p, &o).unwrap().requests, 10);
    let bad = RolloutOptions { temporal_ensemble: Some(-1.0), ..o };
    assert!(rollout(&scene, &station, &task, 3, &mut p, &bad).is_err());
}

/// Plays a program planned on another reset of the scene: a policy whose reach was right
/// for where the object was, not where it is.
struct Stale(Vec<control::JointVector>);

impl ChunkSource for Stale {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        let at = |k: u64| self.0[(k as usize).min(self.0.len() - 1)];
        let actions = (obs.step..obs.step + 50).map(|k| at(k).0.map(|v| v as f32)).collect();
        Ok(ActionReply { start_step: obs.step, actions, infer_ms: 0.0, server_ms: None })
    }
}

/// S3-1's policies fail this way: the open hand arrives beside the bottle and tips it
/// over, and no correction can grasp a bottle lying on its side and stand it on the shelf.
/// Here the reach is the one planned for the bottle 3 cm nearer the robot than nominal;
/// this reset put it 2.9 cm beyond nominal. The monitor proposes a recovery while the
/// bottle is still standing (tilted past `knock_tilt_deg`); the right hand, left touching
/// it, stands aside (`MonitoredOptions::stand_aside`), and the correction completes the task. Without that check nothing is
/// diagnosed before the time limit and the task fails. (Over the first 16 resets of this
/// seed the stale reach succeeds in 7 with the check, in 3 without.)
#[test]
fn a_knocked_object_is_corrected_before_it_falls() {
    let scene = sim_twin::Scene::load("s3").unwrap();
    let settings = control::LoopConfig::default().validate().unwrap();
    let station = sim_twin::Station::new(Default::default()).unwrap();
    let g = DemoGenerator::for_task(scene, station, settings, Some("S3-1")).unwrap();
    let index = g.task_index("S3-1").unwrap();
    let nearer = sim_twin::reset_sampler::ResetRange { x: [-0.03, -0.03], y: [0.0, 0.0], yaw: [0.0, 0.0] };
    let planned_on = g.twin(1, &[("bottle".to_string(), nearer)].into_iter().collect()).unwrap();
    let (stale, _) = g.plan_correction(&planned_on, index, 1, true).unwrap();
    let seed = motion::demo::attempt_seed(5, "S3-1", 4);
    let bottle = g.twin(seed, &Default::default()).unwrap().reset_sample().groups["bottle"];
    assert!(bottle.dx > 0.02, "the reset puts the bottle away from where the reach was planned: {bottle:?}");

    let run = |knock_tilt_deg: f64| {
        let mut o = options(RunMode::SimCollection);
        o.monitor.knock_tilt_deg = knock_tilt_deg;
        o.stand_aside = true;
        run_monitored(&g, index, seed, 0, &mut Stale(stale.steps.clone()), &o, None).unwrap()
    };
    let caught = run(rsi::monitor::MonitorSettings::default().knock_tilt_deg);
    assert!(caught.record.success && caught.record.corrections_executed >= 1, "{:#?}", caught.events);
    let gate = caught.events.iter().find(|e| e.kind == EpisodeEventKind::Gate).unwrap();
    assert!(gate.reason.contains("tipped the object"), "{gate:?}");
    assert!(caught.events.iter().any(|e| e.reason.contains("once out of the way")), "{:#?}", caught.events);
    let unchecked = run(f64::INFINITY);
    assert!(!unchecked.record.success, "{:#?}", unchecked.events);
}

/// `rsi --live`: a monitored rollout on the live view, in real time, shows the policy
/// and then the correction (`recovery`) to a Foxglove client, and is the same episode
/// as without the view, bit for bit.
#[test]
fn a_watched_rollout_shows_its_correction_and_stays_bit_identical() {
    let g = generator();
    let index = g.task_index("S1-4").unwrap();
    let seed = motion::demo::attempt_seed(11, "S1-4", 0);
    let collect = MonitoredOptions { keep_replay: true, ..options(RunMode::SimCollection) };
    let plain = run_monitored(&g, index, seed, 0, &mut Still, &collect, None).unwrap();
    let bind = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
    let station = sim_twin::Station::new(Default::default()).unwrap();
    let watch = std::sync::Arc::new(rsi::eval::watch::Watch::start(bind, &station, Default::default()).unwrap());
    let url = format!("ws://127.0.0.1:{}", watch.port());
    let client = testkit::node::live_client(&url, 60.0, "read", &["/session", "/tf"]);
    // Let the client subscribe before the episode starts.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let watched = MonitoredOptions { watch: Some(watch.clone()), ..collect.clone() };
    let t0 = std::time::Instant::now();
    let ep = run_monitored(&g, index, seed, 0, &mut Still, &watched, None).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let _ = std::process::Command::new("kill").args(["-TERM", &client.id().to_string()]).status();
    let out = client.wait_with_output().unwrap();
    let seen: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    let sources = &seen["/session"]["sources"];
    assert_eq!(sources, &serde_json::json!(["policy", "recovery"]), "{}", seen["/session"]);
    assert!(seen["/session"]["sample"]["trial"].as_str().unwrap().starts_with("S1-4 rollout 0"));
    // Paced: the episode took about its simulated length on the wall clock.
    let simulated = ep.replay.as_ref().unwrap().records.len() as f64 / 50.0;
    assert!(wall >= 0.9 * simulated, "{wall:.1} s on the wall clock for {simulated:.1} simulated s");
    assert_eq!(ep.replay.as_ref().unwrap().final_hash, plain.replay.as_ref().unwrap().final_hash);
    assert_eq!(ep.record.success, plain.record.success);
}
