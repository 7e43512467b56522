//! How far an evaluation episode got toward its goal ([`Reached`]), followed from the
//! task's source object after every 50 Hz step. This reads simulator state, as the
//! evaluation's success predicate does; the policy never sees it.

use record::evaluation::Reached;
use sim_twin::Twin;
use sim_twin::scene::TaskSpec;
use sim_twin::success::{SourcePlace, source_place};

/// Horizontal travel of the source's centre from where it lay that counts as moved, m.
pub const MOVED_M: f64 = 0.01;
/// Rise of the source's lowest point above where it lay that counts as lifted, m: above
/// what tipping or a push gives (a toppled bottle's lowest point stays on the table).
pub const LIFTED_M: f64 = 0.02;

/// The furthest [`Reached`] stage of one episode so far.
#[derive(Clone, Debug)]
pub struct ReachTracker {
    start: SourcePlace,
    reached: Reached,
}

impl ReachTracker {
    /// Starts from the source's place on the reset scene (`None` for a task whose
    /// objects are not in the scene).
    pub fn new(twin: &Twin, task: &TaskSpec) -> Option<Self> {
        Some(ReachTracker { start: source_place(twin, task)?, reached: Reached::Untouched })
    }

    /// Takes in the twin's current state.
    pub fn observe(&mut self, twin: &Twin, task: &TaskSpec) {
        if let Some(now) = source_place(twin, task) {
            self.reached = self.reached.max(stage(&self.start, &now));
        }
    }

    /// The furthest stage seen.
    pub fn reached(&self) -> Reached {
        self.reached
    }
}

/// The stage one state shows, from where the source lay at the start.
fn stage(start: &SourcePlace, now: &SourcePlace) -> Reached {
    let lifted = now.bottom_m - start.bottom_m >= LIFTED_M;
    let travel = (now.center_xy_m[0] - start.center_xy_m[0]).hypot(now.center_xy_m[1] - start.center_xy_m[1]);
    if lifted && now.over_target {
        Reached::OverTarget
    } else if lifted {
        Reached::Lifted
    } else if travel >= MOVED_M {
        Reached::Moved
    } else {
        Reached::Untouched
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn place(bottom: f64, x: f64, over: bool) -> SourcePlace {
        SourcePlace { bottom_m: bottom, center_xy_m: [x, 0.2], over_target: over }
    }

    #[test]
    fn a_state_is_staged_by_rise_travel_and_the_target_below() {
        let start = place(0.0, 0.3, false);
        assert_eq!(stage(&start, &place(0.0, 0.305, false)), Reached::Untouched);
        assert_eq!(stage(&start, &place(0.001, 0.32, false)), Reached::Moved);
        // Pushed over the target on the table is not carried over it.
        assert_eq!(stage(&start, &place(0.0, 0.4, true)), Reached::Moved);
        assert_eq!(stage(&start, &place(0.025, 0.3, false)), Reached::Lifted);
        assert_eq!(stage(&start, &place(0.06, 0.5, true)), Reached::OverTarget);
    }

    #[test]
    fn a_twin_episode_is_followed_to_its_furthest_stage() {
        let scene = sim_twin::Scene::load("s3").unwrap();
        let station = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap();
        let task = scene.spec.tasks.iter().find(|t| t.id == "S3-4").unwrap().clone();
        let mut twin = Twin::with_ranges(scene.clone(), station, 0, &Default::default()).unwrap();
        let (wrapper, can) = (scene.object_index("candy_wrapper").unwrap(), scene.object_index("can").unwrap());
        let mut tracker = ReachTracker::new(&twin, &task).unwrap();
        for _ in 0..50 {
            twin.step();
            tracker.observe(&twin, &task);
        }
        assert_eq!(tracker.reached(), Reached::Untouched, "nothing touches the wrapper");
        let lay = twin.object_pose(wrapper);
        let mut put = |twin: &mut Twin, dx: f64, dz: f64, over_can: bool| {
            let mut pose = if over_can { twin.object_pose(can) } else { lay };
            pose.translation.vector += nalgebra::Vector3::new(dx, 0.0, dz);
            if over_can {
                pose.rotation = lay.rotation;
            }
            twin.place_object(wrapper, &pose);
            // Colliders follow a placed body at the next step; one step falls 2 mm.
            twin.step();
            tracker.observe(twin, &task);
            tracker.reached()
        };
        assert_eq!(put(&mut twin, 0.015, 0.0, false), Reached::Moved);
        assert_eq!(put(&mut twin, 0.0, 0.05, false), Reached::Lifted);
        assert_eq!(put(&mut twin, 0.0, 0.15, true), Reached::OverTarget);
        // Dropped back on the table afterwards: the furthest stage stays.
        assert_eq!(put(&mut twin, 0.0, 0.0, false), Reached::OverTarget);
    }
}
