//! A real single-node Slurm cluster for a test: its own munge daemon (own socket and key)
//! and a `slurmctld` and `slurmd` on free loopback ports, with state, spool and logs in a
//! folder of the test's. Debian's `slurmctld`, `slurmd`, `slurm-client` and `munge`
//! (`scripts/system-deps.sh` installs them); `slurmd` runs jobs as root, so the cluster
//! needs root, as CI has. Dropping the cluster stops its daemons.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running cluster; [`Cluster::command`] runs a Slurm client against it.
pub struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<Child>,
}

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    l.local_addr().expect("its address").port()
}

fn hostname() -> String {
    let out = Command::new("hostname").arg("-s").output().expect("hostname runs");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

fn need(tool: &str) {
    let found =
        Command::new("sh").arg("-c").arg(format!("command -v {tool}")).output().is_ok_and(|o| o.status.success());
    assert!(found, "{tool} is not installed: scripts/system-deps.sh installs Slurm and munge");
}

impl Cluster {
    /// Starts a cluster of this machine's `cpus` CPUs in `dir` and waits until its
    /// node is idle.
    pub fn start(dir: &Path, cpus: usize) -> Cluster {
        for tool in ["munged", "slurmctld", "slurmd", "sbatch", "sinfo"] {
            need(tool);
        }
        // SAFETY: getuid has no preconditions.
        assert_eq!(unsafe { libc_getuid() }, 0, "slurmd runs jobs as root: run this test as root (CI does)");
        let munge = dir.join("munge");
        for d in [dir.join("state"), dir.join("spool"), munge.clone()] {
            std::fs::create_dir_all(&d).expect("cluster folders");
        }
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&munge, std::fs::Permissions::from_mode(0o700)).expect("chmod munge");
        let key = munge.join("key");
        let mut bytes = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes))
            .expect("a munge key");
        std::fs::write(&key, &bytes).expect("writing the munge key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).expect("chmod key");
        let socket = munge.join("socket");
        let mut daemons = Vec::new();
        let log = |name: &str| std::fs::File::create(dir.join(format!("{name}.out"))).expect("a daemon log");
        daemons.push(
            Command::new("munged")
                .arg("--foreground")
                .arg("--force")
                .arg(format!("--socket={}", socket.display()))
                .arg(format!("--key-file={}", key.display()))
                .arg(format!("--pid-file={}", munge.join("pid").display()))
                .arg(format!("--log-file={}", munge.join("log").display()))
                .arg(format!("--seed-file={}", munge.join("seed").display()))
                .stdout(Stdio::null())
                .stderr(log("munged"))
                .spawn()
                .expect("munged starts"),
        );
        let t0 = Instant::now();
        while !socket.exists() {
            assert!(t0.elapsed() < Duration::from_secs(10), "munged made no socket");
            std::thread::sleep(Duration::from_millis(20));
        }
        let host = hostname();
        let d = dir.display();
        let conf = dir.join("slurm.conf");
        let text = format!(
            "ClusterName=embodirsi-test\nSlurmctldHost={host}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n\
             AuthType=auth/munge\nAuthInfo=socket={socket}\nCredType=cred/munge\n\
             SlurmctldPort={ctld}\nSlurmdPort={slurmd}\nStateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\nMpiDefault=none\nReturnToService=2\nJobCompType=jobcomp/none\n\
             AccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\n\
             SwitchType=switch/none\nSchedulerParameters=sched_interval=1\nMinJobAge=600\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
             PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            socket = socket.display(),
            ctld = free_port(),
            slurmd = free_port(),
        );
        std::fs::write(&conf, text).expect("writing slurm.conf");
        for (daemon, extra) in [("slurmctld", &["-i"][..]), ("slurmd", &[][..])] {
            daemons.push(
                Command::new(daemon)
                    .arg("-D")
                    .args(extra)
                    .arg("-f")
                    .arg(&conf)
                    .env("SLURM_CONF", &conf)
                    .stdout(Stdio::null())
                    .stderr(log(daemon))
                    .spawn()
                    .unwrap_or_else(|e| panic!("{daemon} starts: {e}")),
            );
        }
        let cluster = Cluster { dir: dir.into(), conf, daemons };
        let t0 = Instant::now();
        loop {
            let out = cluster.command("sinfo").args(["-h", "-o", "%T"]).output().expect("sinfo runs");
            if String::from_utf8_lossy(&out.stdout).trim() == "idle" {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "the node is not idle: {}", cluster.logs());
            std::thread::sleep(Duration::from_millis(200));
        }
        cluster
    }

    /// A Slurm client command (`sbatch`, `squeue`, `sacct`...) aimed at this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// The daemons' logs, for a failing test's message.
    pub fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log", "slurmctld.out", "slurmd.out", "munged.out"]
            .iter()
            .map(|f| format!("--- {f}\n{}", std::fs::read_to_string(self.dir.join(f)).unwrap_or_default()))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Waits until no job is pending or running (or `timeout` passes: false).
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            let out = self.command("squeue").args(["-h", "-o", "%i %T"]).output().expect("squeue runs");
            if out.status.success() && String::from_utf8_lossy(&out.stdout).trim().is_empty() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(250));
        }
        false
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // The node daemon, the controller, then munge, which both authenticate with.
        for d in self.daemons.iter_mut().rev() {
            let _ = d.kill();
            let _ = d.wait();
        }
    }
}

unsafe extern "C" {
    #[link_name = "getuid"]
    fn libc_getuid() -> u32;
}
