//! The control loop drives the twin through the same robot interface as the hardware:
//! lockstep runs are bit-identical, and the loop's safety holds against the physics.

use control::{
    ActionChunk, Event, JointVector, LockstepSession, LoopChannels, LoopConfig, Source, StopCause, TickRecord,
};
use sim_twin::{ArmKind, Scene, Station, Twin};

fn chunk(home: &JointVector, start_step: u64) -> ActionChunk {
    let mut targets = [*home; 50];
    for (i, t) in targets.iter_mut().enumerate() {
        let phase = (start_step + i as u64) as f64 * 0.03;
        t[1] = home[1] + 0.8 * (1.0 - phase.cos());
        t[2] = home[2] - 0.7 * (1.0 - phase.cos());
        t[6] = 0.5 + 0.5 * phase.cos();
        t[8] = home[8] + 0.5 * (1.0 - phase.cos());
    }
    ActionChunk::from_slice(start_step, &targets).unwrap()
}

/// Runs an episode: policy chunks every 25 steps until `last_chunk_step`, for `ticks` ticks.
fn episode(seed: u64, ticks: u64, last_chunk_step: u64) -> (Vec<TickRecord>, Vec<control::TimedEvent>, u64) {
    let mut twin = Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), seed).unwrap();
    let settings = LoopConfig::default().validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let (mut session, _) = LockstepSession::start(&mut twin, settings, &mut channels).unwrap();
    let home = twin.station().home;
    assert!(session.start_policy());
    let (mut records, mut events) = (Vec::new(), Vec::new());
    let mut next = 0;
    for _ in 0..ticks {
        let step = session.next_step();
        if step >= next && next <= last_chunk_step {
            session.client.policy_chunks.enqueue(chunk(&home, next)).unwrap();
            next += 25;
        }
        session.tick(&mut twin);
        records.extend(std::iter::from_fn(|| session.client.records.dequeue()));
        events.extend(std::iter::from_fn(|| session.client.events.dequeue()));
    }
    (records, events, twin.state_hash())
}

#[test]
fn lockstep_episodes_in_the_twin_are_bit_identical() {
    let (ra, ea, ha) = episode(3, 1500, 100);
    let (rb, eb, hb) = episode(3, 1500, 100);
    assert_eq!(ha, hb);
    assert_eq!(ra, rb);
    assert_eq!(ea, eb);
    assert!(ra.iter().any(|r| r.source == Source::Policy));
    // The arm really moved: the shoulder followed the policy.
    let moved = ra.iter().map(|r| r.state.position[1]).fold(f64::MIN, f64::max);
    assert!(moved > 0.5, "shoulder reached {moved}");
    let (_, _, hc) = episode(4, 1500, 100);
    assert_ne!(ha, hc, "another seed, another episode");
}

#[test]
fn a_stale_policy_stops_the_twin_arms_at_the_budget() {
    // One chunk (steps 0..49, valid until 0.98 s); default budgets hold at +0.1 s, stop at +1 s.
    let (records, events, _) = episode(1, 1200, 0);
    let stop = events
        .iter()
        .find(|e| {
            matches!(e.event, Event::SourceChanged { to: Source::Stopped, stop_cause: Some(StopCause::Watchdog), .. })
        })
        .expect("a watchdog stop");
    assert_eq!(stop.tick, 490 + 500);
    let last = records.last().unwrap();
    assert!(
        last.state.velocity.0.iter().take(6).all(|v| v.abs() < 1e-3),
        "the arm came to rest: {:?}",
        last.state.velocity
    );
}
