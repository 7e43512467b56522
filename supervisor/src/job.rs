//! Durable jobs: a skill runs as a child process of its own session, under a small
//! wrapper (`embodirsi workflow job-exec`) that outlives the supervisor. The wrapper
//! writes, in the job's folder, its `pid` (with the process's start time, so a reused
//! pid is not mistaken for it), a `heartbeat` every second, the skill's output to `log`,
//! and last `exit.json` with the skill's exit status. A restarted supervisor reconciles
//! each job from these files alone: exited (its status is there), still running (the
//! same process is alive: reattached) or lost (neither: scheduled again).

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::skill::{JOB_DIR, PROGRAM};

/// The skill's stdout and stderr.
pub const LOG: &str = "log";
/// Unix time, s, rewritten every [`HEARTBEAT_PERIOD`].
pub const HEARTBEAT: &str = "heartbeat";
/// The skill's exit status, written last.
pub const EXIT: &str = "exit.json";
/// The wrapper's `pid start_time`.
pub const PID: &str = "pid";
/// How often the wrapper writes its heartbeat.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// How long a policy server may take to accept connections.
pub const SERVER_START_TIMEOUT: Duration = Duration::from_secs(120);

/// How the skill's process ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExitStatus {
    /// Exit code, if it exited.
    pub code: Option<i32>,
    /// The signal that ended it, if one did.
    pub signal: Option<i32>,
}

impl ExitStatus {
    /// True for exit code 0.
    pub fn success(&self) -> bool {
        self.code == Some(0)
    }

    /// For messages: "exit code 3" or "killed by signal 9".
    pub fn describe(&self) -> String {
        match (self.code, self.signal) {
            (Some(c), _) => format!("exit code {c}"),
            (None, Some(s)) => format!("killed by signal {s}"),
            (None, None) => "no exit status".into(),
        }
    }
}

/// What the job's files say about it.
#[derive(Clone, Debug, PartialEq)]
pub enum Liveness {
    /// The skill exited with this status.
    Exited(ExitStatus),
    /// The wrapper is alive.
    Alive,
    /// Neither: the process is gone without an exit status.
    Gone,
}

/// Start time of process `pid` (clock ticks since boot, `/proc/PID/stat` field 22) and
/// whether it is a zombie; `None` when there is no such process.
fn process_start(pid: i64) -> Option<(u64, bool)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: split after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let zombie = fields.first() == Some(&"Z");
    Some((fields.get(19)?.parse().ok()?, zombie))
}

fn read_exit(dir: &Path) -> Option<ExitStatus> {
    serde_json::from_str(&std::fs::read_to_string(dir.join(EXIT)).ok()?).ok()
}

/// The wrapper's pid, as it recorded it.
pub fn wrapper_pid(dir: &Path) -> Option<(i64, u64)> {
    let text = std::fs::read_to_string(dir.join(PID)).ok()?;
    let mut it = text.split_whitespace();
    Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
}

/// Reconciles a job from its folder (see the module docs).
pub fn liveness(dir: &Path) -> Liveness {
    if let Some(status) = read_exit(dir) {
        return Liveness::Exited(status);
    }
    if let Some((pid, started)) = wrapper_pid(dir)
        && let Some((now_started, zombie)) = process_start(pid)
        && now_started == started
        && !zombie
    {
        return Liveness::Alive;
    }
    // The wrapper may have written its status between the two reads.
    match read_exit(dir) {
        Some(status) => Liveness::Exited(status),
        None => Liveness::Gone,
    }
}

/// Unix time of the job's last heartbeat, s.
pub fn last_heartbeat(dir: &Path) -> Option<f64> {
    std::fs::read_to_string(dir.join(HEARTBEAT)).ok()?.trim().parse().ok()
}

/// Starts job folder `dir`'s wrapper around `argv` (and `server`, a policy server it
/// starts first) in a session of its own, so that the supervisor's end is not the job's.
/// [`PROGRAM`] in either argv becomes `program`, and [`JOB_DIR`] in any argument `dir`.
pub fn spawn(program: &Path, dir: &Path, argv: &[String], server: Option<&[String]>) -> Result<Child> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let log_path = dir.join(LOG);
    let log =
        std::fs::OpenOptions::new().create(true).append(true).open(&log_path).map_err(|e| Error::io(&log_path, e))?;
    let err = log.try_clone().map_err(|e| Error::io(&log_path, e))?;
    let fill = |a: &String| match a == PROGRAM {
        true => program.display().to_string(),
        false => a.replace(JOB_DIR, &dir.display().to_string()),
    };
    let mut cmd = Command::new(program);
    cmd.args(["workflow", "job-exec", "--job-dir"]).arg(dir);
    if let Some(server) = server {
        let server: Vec<String> = server.iter().map(fill).collect();
        cmd.arg("--server").arg(serde_json::to_string(&server).unwrap_or_default());
    }
    cmd.arg("--").args(argv.iter().map(fill));
    cmd.stdin(Stdio::null()).stdout(log).stderr(err);
    // SAFETY: setsid is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            if libc::setsid() < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn().map_err(|e| Error::io(program, e))
}

/// CPU time used so far by the processes of the job's session (the skill, a policy server
/// it started; not the wrapper, whose heartbeat is not the job's work), s. `None` when
/// the job's wrapper is not alive.
pub fn session_cpu_seconds(dir: &Path) -> Option<f64> {
    let (sid, started) = wrapper_pid(dir)?;
    if process_start(sid).is_none_or(|(s, zombie)| s != started || zombie) {
        return None;
    }
    // SAFETY: sysconf has no memory effects.
    let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let ticks: u64 = session_processes(sid).iter().filter(|(pid, _)| *pid != sid).map(|(_, t)| t).sum();
    Some(ticks as f64 / ticks_per_s)
}

/// Every process of session `sid` with the CPU time it and its reaped children used,
/// clock ticks (so that the session's sum does not drop when a child exits; the
/// wrapper's own children are the skill itself, counted while it runs).
pub fn session_processes(sid: i64) -> Vec<(i64, u64)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(|n| n.parse::<i64>().ok()) else { continue };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        // Fields after the command name: state is field 3, session 6, utime 14, stime 15,
        // the reaped children's cutime 16 and cstime 17.
        let Some(rest) = stat.rfind(')').map(|i| &stat[i + 1..]) else { continue };
        let f: Vec<&str> = rest.split_whitespace().collect();
        if f.get(3).and_then(|s| s.parse::<i64>().ok()) == Some(sid) {
            let field = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            out.push((pid, field(11) + field(12) + field(13) + field(14)));
        }
    }
    out
}

/// Bytes in the job's log so far.
pub fn log_len(dir: &Path) -> u64 {
    std::fs::metadata(dir.join(LOG)).map_or(0, |m| m.len())
}

/// Ends a running job and waits up to `grace` for it: SIGTERM to its session's process
/// group, then SIGKILL to what is left (a process that ignores SIGTERM).
pub fn stop_job(dir: &Path, grace: Duration) {
    terminate(dir);
    let t0 = Instant::now();
    while liveness(dir) == Liveness::Alive && t0.elapsed() < grace {
        std::thread::sleep(Duration::from_millis(50));
    }
    // What is left of the job's session (a session id is not reused while it has a
    // process, so these are the job's even after the wrapper ended).
    let Some((sid, _)) = wrapper_pid(dir) else { return };
    for (pid, _) in session_processes(sid) {
        // SAFETY: kill has no memory effects.
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGKILL);
        }
    }
}

/// Ends a running job: SIGTERM to its session's process group (the wrapper, the skill,
/// a policy server).
pub fn terminate(dir: &Path) {
    if let Some((pid, started)) = wrapper_pid(dir)
        && process_start(pid).is_some_and(|(s, _)| s == started)
    {
        // SAFETY: kill has no memory effects; a negative pid names the process group.
        unsafe {
            libc::kill(-(pid as libc::pid_t), libc::SIGTERM);
        }
    }
}

/// The project's durable write (a reader sees the old file or the new one, never a part).
fn write_atomic(path: &Path, text: &str) -> record::Result<()> {
    record::durable::write_atomic(path, text.as_bytes())
}

/// A free loopback port (the kernel's pick; a race with another process binding it is
/// caught by the server failing to start).
pub(crate) fn free_port() -> std::io::Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// Starts the policy server and waits until it accepts connections on `port`.
pub(crate) fn start_server(argv: &[String], port: &str) -> anyhow::Result<Child> {
    let argv: Vec<String> = argv.iter().map(|a| a.replace("{port}", port)).collect();
    eprintln!("job-exec: starting the policy server: {}", argv.join(" "));
    let mut child = Command::new(&argv[0]).args(&argv[1..]).stdin(Stdio::null()).spawn()?;
    let addr = SocketAddr::from(([127, 0, 0, 1], port.parse::<u16>()?));
    let start = Instant::now();
    loop {
        if TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
            return Ok(child);
        }
        if let Some(status) = child.try_wait()? {
            anyhow::bail!("the policy server exited before it served ({status})");
        }
        if start.elapsed() > SERVER_START_TIMEOUT {
            let _ = child.kill();
            anyhow::bail!("the policy server did not accept connections on {addr} within {SERVER_START_TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Stops a policy server: SIGTERM, then SIGKILL after 10 s.
pub(crate) fn stop(child: &mut Child) {
    // SAFETY: kill has no memory effects.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(10) {
        if matches!(child.try_wait(), Ok(Some(_))) {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// The wrapper's body (`embodirsi workflow job-exec`): records its pid, starts the policy
/// server if there is one, runs `argv` with its heartbeat going, and writes the exit
/// status. Returns the exit code to exit with.
pub fn exec(dir: &Path, argv: &[String], server: Option<&[String]>) -> anyhow::Result<i32> {
    anyhow::ensure!(!argv.is_empty(), "job-exec: no command");
    let pid = i64::from(std::process::id());
    let started = process_start(pid).map(|(s, _)| s).unwrap_or(0);
    write_atomic(&dir.join(PID), &format!("{pid} {started}\n"))?;
    let heartbeat = dir.join(HEARTBEAT);
    std::thread::spawn(move || {
        loop {
            let _ = write_atomic(&heartbeat, &format!("{}\n", crate::store::now()));
            std::thread::sleep(HEARTBEAT_PERIOD);
        }
    });
    let (mut server, argv) = match server {
        None => (None, argv.to_vec()),
        Some(s) => {
            let port = free_port()?.to_string();
            match start_server(s, &port) {
                Ok(child) => (Some(child), argv.iter().map(|a| a.replace("{port}", &port)).collect()),
                Err(e) => {
                    eprintln!("job-exec: {e:#}");
                    let failed = ExitStatus { code: Some(1), signal: None };
                    write_atomic(&dir.join(EXIT), &serde_json::to_string(&failed)?)?;
                    return Ok(1);
                }
            }
        }
    };
    eprintln!("job-exec: {}", argv.join(" "));
    let status = match Command::new(&argv[0]).args(&argv[1..]).stdin(Stdio::null()).status() {
        Ok(s) => ExitStatus { code: s.code(), signal: s.signal() },
        Err(e) => {
            eprintln!("job-exec: cannot start {}: {e}", argv[0]);
            ExitStatus { code: Some(127), signal: None }
        }
    };
    if let Some(server) = &mut server {
        stop(server);
    }
    eprintln!("job-exec: {}", status.describe());
    write_atomic(&dir.join(EXIT), &serde_json::to_string(&status)?)?;
    Ok(status.code.unwrap_or(1))
}

/// The job's log, its last `max_bytes` at most (from a line start where it cut).
pub fn log_tail(dir: &Path, max_bytes: usize) -> Result<String> {
    let path = dir.join(LOG);
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
    let start = bytes.len().saturating_sub(max_bytes);
    let tail = String::from_utf8_lossy(&bytes[start..]).into_owned();
    Ok(match (start > 0, tail.find('\n')) {
        (true, Some(nl)) => tail[nl + 1..].to_string(),
        _ => tail,
    })
}

/// The log file of the job in folder `dir`.
pub fn log_path(dir: &Path) -> PathBuf {
    dir.join(LOG)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_alive_and_a_missing_one_is_gone() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(liveness(dir.path()), Liveness::Gone);
        let me = i64::from(std::process::id());
        let (started, zombie) = process_start(me).unwrap();
        assert!(!zombie);
        std::fs::write(dir.path().join(PID), format!("{me} {started}")).unwrap();
        assert_eq!(liveness(dir.path()), Liveness::Alive);
        // Same pid, another start time: a reused pid, not the job.
        std::fs::write(dir.path().join(PID), format!("{me} {}", started + 1)).unwrap();
        assert_eq!(liveness(dir.path()), Liveness::Gone);
        write_atomic(&dir.path().join(EXIT), r#"{"code":3,"signal":null}"#).unwrap();
        assert_eq!(liveness(dir.path()), Liveness::Exited(ExitStatus { code: Some(3), signal: None }));
    }

    #[test]
    fn a_log_tail_starts_at_a_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(LOG), "first line\nsecond line\nthird\n").unwrap();
        assert_eq!(log_tail(dir.path(), 15).unwrap(), "third\n");
        assert_eq!(log_tail(dir.path(), 1000).unwrap(), "first line\nsecond line\nthird\n");
    }
}
