//! Action-chunk execution: 50 Hz chunks of targets interpolated to the control rate, new chunks cross-faded in.

use serde::{Deserialize, Serialize};

use crate::events::RejectReason;
use crate::joint::JointVector;

/// Most steps one chunk can carry (ALOHA / pi0.5 use 50).
pub const MAX_CHUNK_LEN: usize = 64;

/// A chunk of policy (or recovery) targets, one per policy step.
///
/// Step `s` is due at `origin + s * step_period` on the loop clock, where the origin
/// is the tick the policy was started at (see [`crate::ControlInput::StartPolicy`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionChunk {
    /// Policy step of `targets[0]`.
    pub start_step: u64,
    /// Number of valid targets (1..=[`MAX_CHUNK_LEN`]).
    pub len: u16,
    /// Joint targets (rad; grippers normalized), `len` of them used.
    #[serde(with = "chunk_targets")]
    pub targets: [JointVector; MAX_CHUNK_LEN],
}

mod chunk_targets {
    use serde::{Deserializer, Serialize, Serializer};

    use super::MAX_CHUNK_LEN;
    use crate::joint::JointVector;

    pub fn serialize<S: Serializer>(t: &[JointVector; MAX_CHUNK_LEN], s: S) -> Result<S::Ok, S::Error> {
        t.as_slice().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[JointVector; MAX_CHUNK_LEN], D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = [JointVector; MAX_CHUNK_LEN];
            fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
                write!(f, "at most {MAX_CHUNK_LEN} joint vectors")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut out = [JointVector::ZERO; MAX_CHUNK_LEN];
                let mut n = 0;
                while let Some(v) = seq.next_element::<JointVector>()? {
                    if n == MAX_CHUNK_LEN {
                        return Err(serde::de::Error::invalid_length(n + 1, &self));
                    }
                    out[n] = v;
                    n += 1;
                }
                Ok(out)
            }
        }
        d.deserialize_seq(V)
    }
}

impl ActionChunk {
    /// A chunk from a slice of targets (at most [`MAX_CHUNK_LEN`]; extra targets are an error).
    pub fn from_slice(start_step: u64, targets: &[JointVector]) -> Result<Self, RejectReason> {
        if targets.is_empty() || targets.len() > MAX_CHUNK_LEN {
            return Err(RejectReason::BadChunkLength);
        }
        let mut t = [JointVector::ZERO; MAX_CHUNK_LEN];
        t[..targets.len()].copy_from_slice(targets);
        Ok(ActionChunk { start_step, len: targets.len() as u16, targets: t })
    }

    /// The valid targets.
    pub fn steps(&self) -> &[JointVector] {
        &self.targets[..(self.len as usize).min(MAX_CHUNK_LEN)]
    }

    fn validate(&self) -> Result<(), RejectReason> {
        if self.len == 0 || self.len as usize > MAX_CHUNK_LEN {
            return Err(RejectReason::BadChunkLength);
        }
        if !self.steps().iter().all(JointVector::is_finite) {
            return Err(RejectReason::NonFinite);
        }
        Ok(())
    }

    /// Target at fractional policy step `step`: a Catmull-Rom (cubic Hermite) curve
    /// through the targets, first / last held outside the chunk.
    ///
    /// Linear interpolation would be simpler but its velocity jumps at every policy
    /// step; at a 500 Hz to 1 kHz tick that is an acceleration spike of
    /// (change of slope) / tick, which the limiter would have to clamp every step.
    /// The cubic keeps the velocity continuous and passes through every target.
    fn target_at(&self, step: f64) -> JointVector {
        let steps = self.steps();
        let f = step - self.start_step as f64;
        if f <= 0.0 {
            return steps[0];
        }
        let i = libm::floor(f) as usize;
        if i + 1 >= steps.len() {
            return steps[steps.len() - 1];
        }
        let u = f - i as f64;
        let (u2, u3) = (u * u, u * u * u);
        let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
        let h10 = u3 - 2.0 * u2 + u;
        let h01 = -2.0 * u3 + 3.0 * u2;
        let h11 = u3 - u2;
        let (p1, p2) = (&steps[i], &steps[i + 1]);
        let p0 = if i > 0 { &steps[i - 1] } else { p1 };
        let p3 = if i + 2 < steps.len() { &steps[i + 2] } else { p2 };
        // One-sided tangents at the chunk's ends: the curve starts and ends with the
        // slope of its first / last segment.
        let (s0, s3) = (if i > 0 { 0.5 } else { 1.0 }, if i + 2 < steps.len() { 0.5 } else { 1.0 });
        let mut out = *p1;
        for j in 0..out.0.len() {
            let m1 = s0 * (p2[j] - p0[j]);
            let m2 = s3 * (p3[j] - p1[j]);
            out[j] = h00 * p1[j] + h10 * m1 + h01 * p2[j] + h11 * m2;
        }
        out
    }
}

/// Executes chunks of one source at the control rate.
///
/// A new chunk takes over at the current time's step; over `blend_ns` the output
/// cross-fades from the old chunk's target to the new one's, so a new chunk that
/// disagrees with the old never makes a step. A chunk whose first step lies in the
/// future waits until that step is due.
#[derive(Clone, Debug)]
pub struct ChunkScheduler {
    step_ns: u64,
    blend_ns: u64,
    origin_ns: u64,
    current: Option<ActionChunk>,
    previous: Option<ActionChunk>,
    pending: Option<ActionChunk>,
    switched_ns: u64,
}

impl ChunkScheduler {
    /// A scheduler with policy steps of `step_ns` (20 ms at 50 Hz) and a cross-fade of `blend_ns`.
    pub fn new(step_ns: u64, blend_ns: u64) -> Self {
        ChunkScheduler {
            step_ns: step_ns.max(1),
            blend_ns,
            origin_ns: 0,
            current: None,
            previous: None,
            pending: None,
            switched_ns: 0,
        }
    }

    /// Forgets all chunks; policy step 0 is now at `origin_ns`.
    pub fn restart(&mut self, origin_ns: u64) {
        self.origin_ns = origin_ns;
        self.current = None;
        self.previous = None;
        self.pending = None;
    }

    /// Forgets all chunks but keeps the step origin (the source resumes from the current state).
    pub fn clear(&mut self) {
        self.current = None;
        self.previous = None;
        self.pending = None;
    }

    /// Policy step at loop time `now_ns`, whole steps since the origin.
    pub fn step_at(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.origin_ns) / self.step_ns
    }

    /// Loop time at which policy step `step` is due, ns.
    pub fn time_of_step(&self, step: u64) -> u64 {
        self.origin_ns.saturating_add(step.saturating_mul(self.step_ns))
    }

    /// Accepts a chunk; returns the loop time until which it provides targets.
    pub fn accept(&mut self, chunk: &ActionChunk, now_ns: u64) -> Result<u64, RejectReason> {
        chunk.validate()?;
        let until = self.time_of_step(chunk.start_step + chunk.len as u64 - 1);
        if self.time_of_step(chunk.start_step) > now_ns && self.current.is_some() {
            self.pending = Some(*chunk);
        } else {
            self.switch_to(chunk, now_ns);
        }
        Ok(until)
    }

    fn switch_to(&mut self, chunk: &ActionChunk, now_ns: u64) {
        self.previous = self.current.take();
        self.current = Some(*chunk);
        self.switched_ns = now_ns;
    }

    /// Target at loop time `now_ns`, or `None` before any chunk arrived.
    pub fn target_at(&mut self, now_ns: u64) -> Option<JointVector> {
        if let Some(p) = self.pending
            && self.time_of_step(p.start_step) <= now_ns
        {
            self.pending = None;
            self.switch_to(&p, now_ns);
        }
        let step = now_ns.saturating_sub(self.origin_ns) as f64 / self.step_ns as f64;
        let current = self.current.as_ref()?.target_at(step);
        let elapsed = now_ns.saturating_sub(self.switched_ns);
        match &self.previous {
            Some(prev) if elapsed < self.blend_ns => {
                let alpha = elapsed as f64 / self.blend_ns as f64;
                Some(prev.target_at(step).lerp(&current, alpha))
            }
            _ => Some(current),
        }
    }

    /// True while a cross-fade between chunks is in progress.
    pub fn is_blending(&self, now_ns: u64) -> bool {
        self.previous.is_some() && now_ns.saturating_sub(self.switched_ns) < self.blend_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STEP: u64 = 20_000_000;

    fn ramp(start_step: u64, len: usize, offset: f64) -> ActionChunk {
        let mut t = [JointVector::ZERO; MAX_CHUNK_LEN];
        for (i, v) in t.iter_mut().take(len).enumerate() {
            *v = JointVector::splat(offset + (start_step as usize + i) as f64 * 0.01);
        }
        ActionChunk { start_step, len: len as u16, targets: t }
    }

    #[test]
    fn targets_are_interpolated_through_every_step() {
        let mut s = ChunkScheduler::new(STEP, 0);
        s.restart(0);
        s.accept(&ramp(0, 50, 0.0), 0).unwrap();
        assert_eq!(s.target_at(0).unwrap()[0], 0.0);
        assert!((s.target_at(7 * STEP).unwrap()[0] - 0.07).abs() < 1e-12);
        // A ramp stays a ramp under the cubic.
        let mid = s.target_at(10 * STEP + STEP / 2).unwrap()[0];
        assert!((mid - 0.105).abs() < 1e-12, "{mid}");
        assert_eq!(s.target_at(100 * STEP).unwrap()[0], 0.49, "holds the last step");
    }

    #[test]
    fn a_new_chunk_takes_over_at_the_matching_step_without_a_jump() {
        let mut s = ChunkScheduler::new(STEP, 2 * STEP);
        s.restart(0);
        s.accept(&ramp(0, 50, 0.0), 0).unwrap();
        let dt = 1_000_000; // 1 kHz
        let mut last = s.target_at(0).unwrap()[0];
        for k in 1..2000u64 {
            let now = k * dt;
            if k == 300 {
                // The new chunk starts at the step now due and disagrees by 0.05.
                let chunk = ramp(s.step_at(now), 50, 0.05);
                s.accept(&chunk, now).unwrap();
            }
            let t = s.target_at(now).unwrap()[0];
            assert!((t - last).abs() < 0.002, "jump of {} at tick {k}", t - last);
            last = t;
        }
    }

    #[test]
    fn bad_chunks_are_rejected() {
        let mut s = ChunkScheduler::new(STEP, 0);
        let mut c = ramp(0, 5, 0.0);
        c.targets[2][3] = f64::INFINITY;
        assert_eq!(s.accept(&c, 0), Err(RejectReason::NonFinite));
        c.len = 0;
        assert_eq!(s.accept(&c, 0), Err(RejectReason::BadChunkLength));
        assert!(ActionChunk::from_slice(0, &[JointVector::ZERO; 65]).is_err());
    }
}
