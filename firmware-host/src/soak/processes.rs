//! The three processes of one soak session (the emulator, the policy, the robot
//! process), started as a lab starts them, and what the soak reads off them.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};

/// A child that is killed (and reaped) when dropped, whatever path the soak leaves by,
/// and the file its standard output goes to.
pub struct Reaped(pub Option<Child>, pub PathBuf);

impl Reaped {
    /// The child's pid.
    pub fn pid(&self) -> Option<u32> {
        self.0.as_ref().map(|c| c.id())
    }

    /// Sends `signal` (libc number).
    pub fn signal(&self, signal: i32) {
        if let Some(pid) = self.pid() {
            // SAFETY: kill(2) on a child we have not reaped yet.
            unsafe { libc::kill(pid as i32, signal) };
        }
    }

    /// SIGINT, then waits up to `within` for it to exit (SIGKILL after that); returns its
    /// stdout and whether it exited by itself.
    pub fn interrupt(&mut self, within: Duration) -> (String, bool) {
        self.signal(libc::SIGINT);
        self.wait(within)
    }

    /// Waits up to `within` for the child to exit (SIGKILL after that); returns its stdout
    /// and whether it exited by itself.
    pub fn wait(&mut self, within: Duration) -> (String, bool) {
        let Some(mut child) = self.0.take() else { return (String::new(), false) };
        let deadline = Instant::now() + within;
        let mut by_itself = true;
        while child.try_wait().ok().flatten().is_none() {
            if Instant::now() > deadline {
                let _ = child.kill();
                by_itself = false;
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.wait();
        (std::fs::read_to_string(&self.1).unwrap_or_default(), by_itself)
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Resident memory of a process, KiB (`VmRSS`), or `None` once it is gone.
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// The last line of `stdout` that parses as a JSON object (the reports' convention).
pub fn last_json(stdout: &str) -> Option<serde_json::Value> {
    stdout.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
}

/// Feedback age at which a soak camera counts as lost, ms (its frames come every 67 ms).
pub const CAMERA_STALE_AFTER_MS: f64 = 200.0;

/// The soak's camera rig: the ALOHA three, small and at 15 Hz, so that rendering them
/// leaves the loop its CPU on a small machine.
fn write_rig(dir: &Path) -> Result<PathBuf> {
    let mut text = String::new();
    for (name, fov, mount) in [
        ("cam_high", 55, "{ world = { eye = [-0.12, 0.0, 0.62], look_at = [0.36, 0.0, 0.0] } }"),
        (
            "cam_left_wrist",
            70,
            "{ wrist = { arm = \"left\", xyz = [0.0, 0.06, -0.09], rpy = [-0.35, 0.0, 3.141592653589793] } }",
        ),
        (
            "cam_right_wrist",
            70,
            "{ wrist = { arm = \"right\", xyz = [0.0, 0.06, -0.09], rpy = [-0.35, 0.0, 3.141592653589793] } }",
        ),
    ] {
        text += &format!(
            "[[camera]]\nname = \"{name}\"\nwidth = 160\nheight = 120\nfps = 15\nemulated = true\n\
             stale_after_ms = {CAMERA_STALE_AFTER_MS}\nfov_y_deg = {fov}\nmount = {mount}\n\n"
        );
    }
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, text)?;
    Ok(rig)
}

/// `firmware-host emulate` on the bus in `dir/bus`, with the sway policy's centre as the
/// leader arms' pose and the soak's cameras; returns once its sockets are bound.
pub fn start_emulator(exe: &Path, dir: &Path) -> Result<Reaped> {
    let bus = dir.join("bus");
    let rig = write_rig(dir)?;
    let pose = "[0.0, 0.6, -0.6, 0.0, 0.0, 0.0, 0.5]";
    let config = dir.join("emulate.toml");
    std::fs::write(
        &config,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n[twin]\nscene = \"s1\"\n\
             [cameras]\nrig = {rig:?}\n[emulator]\nleaders = [{{ at_s = 0.0, arm = \"left\", position = {pose} }}, \
             {{ at_s = 0.0, arm = \"right\", position = {pose} }}]\n"
        ),
    )?;
    let out = dir.join("emulator.json");
    let child = Command::new(exe)
        .args(["emulate", "--config"])
        .arg(&config)
        .stdout(Stdio::from(std::fs::File::create(&out)?))
        .stderr(Stdio::from(std::fs::File::create(dir.join("emulator.log"))?))
        .spawn()
        .context("starting the emulator")?;
    let emulator = Reaped(Some(child), out);
    let deadline = Instant::now() + Duration::from_secs(20);
    // The cameras' sockets too: a robot process started before them finds no camera
    // (the 14th session of the first 30-minute soak did).
    let bound = |b: &Path| {
        [
            "can1.dev",
            "emulator.ctl",
            "camera-cam_high.port",
            "camera-cam_left_wrist.port",
            "camera-cam_right_wrist.port",
        ]
        .iter()
        .all(|f| b.join(f).exists())
    };
    while !bound(&bus) {
        if Instant::now() > deadline {
            bail!("the emulator did not bind its sockets in 20 s (see {})", dir.join("emulator.log").display());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(emulator)
}

/// The policy process (`embodirsi-policy --policy sway`) on a free loopback port;
/// returns it and its `ws://` address.
pub fn start_policy(exe: &Path, dir: &Path) -> Result<(Reaped, String)> {
    let mut child = Command::new(exe)
        .args(["--ws", "127.0.0.1:0", "--policy", "sway"])
        .stdout(Stdio::piped())
        .stderr(Stdio::from(std::fs::File::create(dir.join("policy.log"))?))
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let mut line = String::new();
    let mut stdout = BufReader::new(child.stdout.take().ok_or_else(|| anyhow!("no stdout"))?);
    stdout.read_line(&mut line)?;
    // Whatever it prints later is drained, so that it never writes into a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
    let url = line.trim().strip_prefix("serving ").filter(|u| u.starts_with("ws://")).map(str::to_string);
    let policy = Reaped(Some(child), dir.join("policy.log"));
    let url = url.ok_or_else(|| anyhow!("the policy process said {line:?}, not `serving ws://...`"))?;
    Ok((policy, url))
}

/// The run config of one session: HIL collection from the policy at `url` with the
/// emulator's cameras, keys on stdin, the emulator's leader arms for takeovers, a
/// dataset and an MCAP log.
pub fn run_config(dir: &Path, url: &str, seconds: f64, stale_after_ms: f64) -> Result<PathBuf> {
    let config = dir.join("run.toml");
    std::fs::write(
        &config,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n[driver]\nstale_after_ns = {}\n\
             [loop]\nmode = \"hil_collection\"\n[run]\nseconds = {seconds}\n\
             [cameras]\nrig = {:?}\npolicy_image_size = 64\n[policy]\nspec = {url:?}\n[operator]\nkeyboard = true\nleader_arms = true\nleader_takeover_rad = 3.0\n\
             [recording]\nmcap = {:?}\ndataset = {:?}\ntask = \"Place the mouse on the mouse pad.\"\n",
            dir.join("bus"),
            (stale_after_ms * 1e6) as u64,
            dir.join("rig.toml"),
            dir.join("run.mcap"),
            dir.join("dataset"),
        ),
    )?;
    Ok(config)
}

/// `firmware-host run` with its keys on a pipe; returns it and the pipe.
pub fn start_robot(exe: &Path, dir: &Path, config: &Path) -> Result<(Reaped, ChildStdin)> {
    let out = dir.join("robot.json");
    let mut child = Command::new(exe)
        .args(["run", "--config"])
        .arg(config)
        .stdin(Stdio::piped())
        .stdout(Stdio::from(std::fs::File::create(&out)?))
        .stderr(Stdio::from(std::fs::File::create(dir.join("robot.log"))?))
        .spawn()
        .context("starting the robot process")?;
    let keys = child.stdin.take().ok_or_else(|| anyhow!("no stdin"))?;
    Ok((Reaped(Some(child), out), keys))
}

/// Presses `key` on the robot process's keyboard.
pub fn press(keys: &mut ChildStdin, key: char) -> Result<()> {
    keys.write_all(&[key as u8]).and_then(|_| keys.flush()).context("the robot process's keyboard")
}

/// Sends a run-time fault command to the emulator of `dir/bus` (as `firmware-host inject`).
pub fn inject(dir: &Path, command: &str) -> Result<()> {
    crate::emulator::faults::parse_command(command).map_err(|e| anyhow!("{command:?}: {e}"))?;
    let socket = std::os::unix::net::UnixDatagram::unbound()?;
    socket.send_to(command.as_bytes(), dir.join("bus/emulator.ctl")).context("the emulator's control socket")?;
    Ok(())
}
