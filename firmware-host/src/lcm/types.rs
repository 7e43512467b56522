//! LCM message types wire-compatible with `lcm-gen` (the `.lcm` files are in
//! `firmware-host/lcm/`): big-endian fields after an 8-byte fingerprint computed from
//! the member names, types and dimensions exactly as lcm-gen computes it.

/// An LCM primitive type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Primitive {
    /// `int8_t`
    Int8,
    /// `int32_t`
    Int32,
    /// `int64_t`
    Int64,
    /// `double`
    Double,
    /// `boolean`
    Boolean,
    /// `string`
    String,
    /// `byte`
    Byte,
}

impl Primitive {
    fn name(self) -> &'static str {
        match self {
            Primitive::Int8 => "int8_t",
            Primitive::Int32 => "int32_t",
            Primitive::Int64 => "int64_t",
            Primitive::Double => "double",
            Primitive::Boolean => "boolean",
            Primitive::String => "string",
            Primitive::Byte => "byte",
        }
    }
}

/// One member of a struct: name, type, fixed dimensions (empty for a scalar).
#[derive(Clone, Copy, Debug)]
pub struct Member {
    /// Member name.
    pub name: &'static str,
    /// Its primitive type.
    pub ty: Primitive,
    /// Constant dimensions (`double position[14]` -> `&["14"]`).
    pub dims: &'static [&'static str],
}

fn hash_update(v: i64, c: i64) -> i64 {
    // lcm-gen: v = ((v << 8) ^ (v >> 55)) + c, on a signed 64-bit value.
    (v.wrapping_shl(8) ^ (v >> 55)).wrapping_add(c)
}

fn hash_string(mut v: i64, s: &str) -> i64 {
    v = hash_update(v, s.len() as i64);
    for b in s.bytes() {
        v = hash_update(v, b as i8 as i64);
    }
    v
}

/// The fingerprint lcm-gen writes for a struct of primitive members: the base hash over
/// members, rotated left by one bit.
pub fn fingerprint(members: &[Member]) -> u64 {
    let mut v: i64 = 0x1234_5678;
    for m in members {
        v = hash_string(v, m.name);
        v = hash_string(v, m.ty.name());
        v = hash_update(v, m.dims.len() as i64);
        for d in m.dims {
            v = hash_update(v, 0); // LCM_CONST
            v = hash_string(v, d);
        }
    }
    let h = v as u64;
    h.rotate_left(1)
}

/// Reads big-endian fields, never past the end.
pub struct Decoder<'a> {
    b: &'a [u8],
    at: usize,
}

/// A message that is not what its type says.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LcmError {
    /// Too short.
    #[error("LCM message ends at byte {0}")]
    Short(usize),
    /// Another type's fingerprint.
    #[error("LCM fingerprint {got:#018x}, expected {expected:#018x} (another type or version)")]
    Fingerprint {
        /// Received.
        got: u64,
        /// Expected.
        expected: u64,
    },
    /// A string that is not valid.
    #[error("LCM string: {0}")]
    BadString(String),
}

impl<'a> Decoder<'a> {
    /// A decoder over `b` that checks the fingerprint first.
    pub fn new(b: &'a [u8], expected: u64) -> Result<Decoder<'a>, LcmError> {
        let mut d = Decoder { b, at: 0 };
        let got = d.i64()? as u64;
        if got != expected {
            return Err(LcmError::Fingerprint { got, expected });
        }
        Ok(d)
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], LcmError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.b.len()).ok_or(LcmError::Short(self.b.len()))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }

    /// `int8_t`.
    pub fn i8(&mut self) -> Result<i8, LcmError> {
        Ok(self.take(1)?[0] as i8)
    }

    /// `int32_t`.
    pub fn i32(&mut self) -> Result<i32, LcmError> {
        Ok(i32::from_be_bytes(self.take(4)?.try_into().unwrap_or_default()))
    }

    /// `int64_t`.
    pub fn i64(&mut self) -> Result<i64, LcmError> {
        Ok(i64::from_be_bytes(self.take(8)?.try_into().unwrap_or_default()))
    }

    /// `double`.
    pub fn f64(&mut self) -> Result<f64, LcmError> {
        Ok(f64::from_be_bytes(self.take(8)?.try_into().unwrap_or_default()))
    }

    /// `boolean`.
    pub fn bool(&mut self) -> Result<bool, LcmError> {
        Ok(self.take(1)?[0] != 0)
    }

    /// `string` (length including the NUL, bytes, NUL).
    pub fn string(&mut self) -> Result<String, LcmError> {
        let n = self.i32()?;
        if n < 1 {
            return Err(LcmError::BadString(format!("length {n}")));
        }
        let s = self.take(n as usize)?;
        let (text, nul) = s.split_at(s.len() - 1);
        if nul != [0] {
            return Err(LcmError::BadString("not NUL-terminated".into()));
        }
        String::from_utf8(text.to_vec()).map_err(|_| LcmError::BadString("not UTF-8".into()))
    }

    /// `byte x[N]`.
    pub fn bytes<const N: usize>(&mut self) -> Result<[u8; N], LcmError> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    /// `double x[N]`.
    pub fn f64s<const N: usize>(&mut self) -> Result<[f64; N], LcmError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f64()?;
        }
        Ok(out)
    }
}

/// Writes big-endian fields after the fingerprint.
pub struct Encoder(pub Vec<u8>);

impl Encoder {
    /// Starts a message with `fingerprint`.
    pub fn new(fingerprint: u64, capacity: usize) -> Encoder {
        let mut v = Vec::with_capacity(capacity + 8);
        v.extend_from_slice(&fingerprint.to_be_bytes());
        Encoder(v)
    }

    /// `int8_t`.
    pub fn i8(&mut self, x: i8) {
        self.0.push(x as u8);
    }

    /// `int32_t`.
    pub fn i32(&mut self, x: i32) {
        self.0.extend_from_slice(&x.to_be_bytes());
    }

    /// `int64_t`.
    pub fn i64(&mut self, x: i64) {
        self.0.extend_from_slice(&x.to_be_bytes());
    }

    /// `double`, and fixed arrays of them.
    pub fn f64s(&mut self, xs: &[f64]) {
        for x in xs {
            self.0.extend_from_slice(&x.to_be_bytes());
        }
    }

    /// `boolean`.
    pub fn bool(&mut self, x: bool) {
        self.0.push(x as u8);
    }

    /// `byte x[N]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.0.extend_from_slice(b);
    }

    /// `string`.
    pub fn string(&mut self, s: &str) {
        self.i32(s.len() as i32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }
}

const J14: &[&str] = &["14"];
const MAC: &[&str] = &["32"];

/// The members every operator message ends with (`lcm/*.lcm`): the robot session it is
/// signed for, the sender's sequence number and name, and the HMAC ([`super::auth`]).
const SIGNATURE: [Member; 4] = [
    Member { name: "session", ty: Primitive::Int64, dims: &[] },
    Member { name: "sequence", ty: Primitive::Int64, dims: &[] },
    Member { name: "sender", ty: Primitive::String, dims: &[] },
    Member { name: "mac", ty: Primitive::Byte, dims: MAC },
];

/// The signature fields of an operator message.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Signature {
    /// The robot session (`robot_state_t.session`) the message is for.
    pub session: i64,
    /// Increasing per sender within a session.
    pub sequence: i64,
    /// Who sends it (an operator's console, pedal or leader bridge).
    pub sender: String,
    /// HMAC-SHA256 over the channel and the message with this all zeros.
    pub mac: [u8; 32],
}

impl Signature {
    fn encode(&self, e: &mut Encoder, with_mac: bool) {
        e.i64(self.session);
        e.i64(self.sequence);
        e.string(&self.sender);
        e.bytes(if with_mac { &self.mac } else { &[0; 32] });
    }

    fn decode(d: &mut Decoder<'_>) -> Result<Signature, LcmError> {
        Ok(Signature { session: d.i64()?, sequence: d.i64()?, sender: d.string()?, mac: d.bytes()? })
    }
}

/// `embodirsi.robot_state_t`.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotStateMsg {
    /// Loop time, us.
    pub utime: i64,
    /// Control tick.
    pub tick: i64,
    /// Joint positions.
    pub position: [f64; 14],
    /// Joint velocities.
    pub velocity: [f64; 14],
    /// Joint efforts.
    pub effort: [f64; 14],
    /// The command sent.
    pub command: [f64; 14],
    /// Active source (0 hold, 1 policy, 2 recovery, 3 operator, 4 stopped).
    pub source: i8,
    /// Fault bits.
    pub faults: i32,
    /// The operator commands.
    pub intervention: bool,
    /// This run's session: operator messages must be signed for it.
    pub session: i64,
}

impl RobotStateMsg {
    /// Members as in `robot_state_t.lcm`.
    pub const MEMBERS: &'static [Member] = &[
        Member { name: "utime", ty: Primitive::Int64, dims: &[] },
        Member { name: "tick", ty: Primitive::Int64, dims: &[] },
        Member { name: "position", ty: Primitive::Double, dims: J14 },
        Member { name: "velocity", ty: Primitive::Double, dims: J14 },
        Member { name: "effort", ty: Primitive::Double, dims: J14 },
        Member { name: "command", ty: Primitive::Double, dims: J14 },
        Member { name: "source", ty: Primitive::Int8, dims: &[] },
        Member { name: "faults", ty: Primitive::Int32, dims: &[] },
        Member { name: "intervention", ty: Primitive::Boolean, dims: &[] },
        Member { name: "session", ty: Primitive::Int64, dims: &[] },
    ];

    /// Encoded bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut e = Encoder::new(fingerprint(Self::MEMBERS), 16 + 4 * 14 * 8 + 14);
        e.i64(self.utime);
        e.i64(self.tick);
        for a in [&self.position, &self.velocity, &self.effort, &self.command] {
            e.f64s(a);
        }
        e.i8(self.source);
        e.i32(self.faults);
        e.bool(self.intervention);
        e.i64(self.session);
        e.0
    }

    /// Decodes; the fingerprint must match.
    pub fn decode(b: &[u8]) -> Result<RobotStateMsg, LcmError> {
        let mut d = Decoder::new(b, fingerprint(Self::MEMBERS))?;
        Ok(RobotStateMsg {
            utime: d.i64()?,
            tick: d.i64()?,
            position: d.f64s()?,
            velocity: d.f64s()?,
            effort: d.f64s()?,
            command: d.f64s()?,
            source: d.i8()?,
            faults: d.i32()?,
            intervention: d.bool()?,
            session: d.i64()?,
        })
    }
}

/// `embodirsi.joint_command_t`.
#[derive(Clone, Debug, PartialEq)]
pub struct JointCommandMsg {
    /// Sender's time, us.
    pub utime: i64,
    /// Targets.
    pub position: [f64; 14],
    /// The signature.
    pub signature: Signature,
}

impl JointCommandMsg {
    /// Members as in `joint_command_t.lcm`.
    pub const MEMBERS: &'static [Member] = &[
        Member { name: "utime", ty: Primitive::Int64, dims: &[] },
        Member { name: "position", ty: Primitive::Double, dims: J14 },
        SIGNATURE[0],
        SIGNATURE[1],
        SIGNATURE[2],
        SIGNATURE[3],
    ];

    fn encode_with(&self, with_mac: bool) -> Vec<u8> {
        let mut e = Encoder::new(fingerprint(Self::MEMBERS), 8 + 14 * 8 + 52 + self.signature.sender.len());
        e.i64(self.utime);
        e.f64s(&self.position);
        self.signature.encode(&mut e, with_mac);
        e.0
    }

    /// Encoded bytes.
    pub fn encode(&self) -> Vec<u8> {
        self.encode_with(true)
    }

    /// Encoded with the MAC all zeros: what the MAC is taken over.
    pub fn encode_unsigned(&self) -> Vec<u8> {
        self.encode_with(false)
    }

    /// Decodes; the fingerprint must match.
    pub fn decode(b: &[u8]) -> Result<JointCommandMsg, LcmError> {
        let mut d = Decoder::new(b, fingerprint(Self::MEMBERS))?;
        Ok(JointCommandMsg { utime: d.i64()?, position: d.f64s()?, signature: Signature::decode(&mut d)? })
    }
}

/// `embodirsi.operator_event_t`.
#[derive(Clone, Debug, PartialEq)]
pub struct OperatorEventMsg {
    /// Time, us.
    pub utime: i64,
    /// 0 takeover, 1 release, 2 success, 3 failure, 4 re-record, 5 e-stop, 6 next, 7 re-arm.
    pub kind: i8,
    /// Free text.
    pub detail: String,
    /// The signature.
    pub signature: Signature,
}

impl OperatorEventMsg {
    /// Members as in `operator_event_t.lcm`.
    pub const MEMBERS: &'static [Member] = &[
        Member { name: "utime", ty: Primitive::Int64, dims: &[] },
        Member { name: "kind", ty: Primitive::Int8, dims: &[] },
        Member { name: "detail", ty: Primitive::String, dims: &[] },
        SIGNATURE[0],
        SIGNATURE[1],
        SIGNATURE[2],
        SIGNATURE[3],
    ];

    fn encode_with(&self, with_mac: bool) -> Vec<u8> {
        let len = 16 + self.detail.len() + 52 + self.signature.sender.len();
        let mut e = Encoder::new(fingerprint(Self::MEMBERS), len);
        e.i64(self.utime);
        e.i8(self.kind);
        e.string(&self.detail);
        self.signature.encode(&mut e, with_mac);
        e.0
    }

    /// Encoded bytes.
    pub fn encode(&self) -> Vec<u8> {
        self.encode_with(true)
    }

    /// Encoded with the MAC all zeros: what the MAC is taken over.
    pub fn encode_unsigned(&self) -> Vec<u8> {
        self.encode_with(false)
    }

    /// Decodes; the fingerprint must match.
    pub fn decode(b: &[u8]) -> Result<OperatorEventMsg, LcmError> {
        let mut d = Decoder::new(b, fingerprint(Self::MEMBERS))?;
        Ok(OperatorEventMsg {
            utime: d.i64()?,
            kind: d.i8()?,
            detail: d.string()?,
            signature: Signature::decode(&mut d)?,
        })
    }
}

/// `embodirsi.campaign_trial_t`: a campaign's next (or running) trial.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CampaignTrialMsg {
    /// Time, us (`CLOCK_MONOTONIC` of the robot process).
    pub utime: i64,
    /// The run's session (`robot_state_t.session`).
    pub session: i64,
    /// The campaign's fingerprint.
    pub campaign: String,
    /// The slot in the campaign's order, from 0.
    pub trial: i32,
    /// Slots in all.
    pub trials: i32,
    /// Attempts at this slot so far, from 1.
    pub attempt: i32,
    /// Scene id.
    pub scene: String,
    /// Task id.
    pub task: String,
    /// The task's instruction (the policy's prompt).
    pub instruction: String,
    /// The trial's number within its task, from 0.
    pub task_trial: i32,
    /// The reset's seed (`embodirsi eval --seed`'s trial `task_trial` of `task`).
    pub reset_seed: i64,
    /// Where each object goes, for a person.
    pub placement: String,
    /// The trial has started.
    pub running: bool,
    /// No trial is left.
    pub done: bool,
}

impl CampaignTrialMsg {
    /// Members as in `campaign_trial_t.lcm`.
    pub const MEMBERS: &'static [Member] = &[
        Member { name: "utime", ty: Primitive::Int64, dims: &[] },
        Member { name: "session", ty: Primitive::Int64, dims: &[] },
        Member { name: "campaign", ty: Primitive::String, dims: &[] },
        Member { name: "trial", ty: Primitive::Int32, dims: &[] },
        Member { name: "trials", ty: Primitive::Int32, dims: &[] },
        Member { name: "attempt", ty: Primitive::Int32, dims: &[] },
        Member { name: "scene", ty: Primitive::String, dims: &[] },
        Member { name: "task", ty: Primitive::String, dims: &[] },
        Member { name: "instruction", ty: Primitive::String, dims: &[] },
        Member { name: "task_trial", ty: Primitive::Int32, dims: &[] },
        Member { name: "reset_seed", ty: Primitive::Int64, dims: &[] },
        Member { name: "placement", ty: Primitive::String, dims: &[] },
        Member { name: "running", ty: Primitive::Boolean, dims: &[] },
        Member { name: "done", ty: Primitive::Boolean, dims: &[] },
    ];

    /// Encoded bytes.
    pub fn encode(&self) -> Vec<u8> {
        let texts = [&self.campaign, &self.scene, &self.task, &self.instruction, &self.placement];
        let len = 8 + 8 + 4 * 4 + 8 + 2 + texts.iter().map(|s| 5 + s.len()).sum::<usize>();
        let mut e = Encoder::new(fingerprint(Self::MEMBERS), len);
        e.i64(self.utime);
        e.i64(self.session);
        e.string(&self.campaign);
        e.i32(self.trial);
        e.i32(self.trials);
        e.i32(self.attempt);
        e.string(&self.scene);
        e.string(&self.task);
        e.string(&self.instruction);
        e.i32(self.task_trial);
        e.i64(self.reset_seed);
        e.string(&self.placement);
        e.bool(self.running);
        e.bool(self.done);
        e.0
    }

    /// Decodes; the fingerprint must match.
    pub fn decode(b: &[u8]) -> Result<CampaignTrialMsg, LcmError> {
        let mut d = Decoder::new(b, fingerprint(Self::MEMBERS))?;
        Ok(CampaignTrialMsg {
            utime: d.i64()?,
            session: d.i64()?,
            campaign: d.string()?,
            trial: d.i32()?,
            trials: d.i32()?,
            attempt: d.i32()?,
            scene: d.string()?,
            task: d.string()?,
            instruction: d.string()?,
            task_trial: d.i32()?,
            reset_seed: d.i64()?,
            placement: d.string()?,
            running: d.bool()?,
            done: d.bool()?,
        })
    }
}
