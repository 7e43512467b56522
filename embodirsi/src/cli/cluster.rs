//! `embodirsi cluster slurm|k8s`: a stage (`eval ...`, `collect ...` or `rollouts ...`) as N shards on a
//! cluster, and the merge that joins them once every shard succeeded. Writes the scripts
//! (a Slurm job array and a dependent merge job; a Kubernetes Indexed Job and a merge
//! Job) and a `submit.sh` that submits them in order; the stage's own flags are checked
//! here, with the command's own parser, before anything is submitted.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser as _;

use super::emit;

#[derive(clap::Subcommand, Debug)]
pub enum ClusterCmd {
    /// A Slurm job array running the stage's shards (each shard reads its index from
    /// SLURM_ARRAY_TASK_ID) and a merge job that runs after all of them succeed
    /// (`--dependency=afterok`): writes shards.sbatch, merge.sbatch and submit.sh.
    Slurm(SlurmArgs),
    /// A Kubernetes Indexed Job running the stage's shards (JOB_COMPLETION_INDEX) on a
    /// shared volume, and a merge Job: writes shards.yaml, merge.yaml and submit.sh
    /// (kubectl apply, wait for completion, apply the merge).
    K8s(K8sArgs),
}

/// What both schedulers take.
#[derive(clap::Args, Debug)]
pub struct ClusterArgs {
    /// Folder for the scripts, the shards' outputs (`shard-I`), their logs and the
    /// merged result (`merged`), as every node sees it (a shared file system).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Shards: array tasks (Slurm) or completions (Kubernetes).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub(crate) shards: u32,
    /// CPUs per shard (the stage runs with as many --threads).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub(crate) cpus: u32,
    /// The embodirsi binary as the nodes run it (default: this one; in a container
    /// image, `embodirsi` on its PATH).
    #[arg(long)]
    pub(crate) exe: Option<String>,
    /// The stage, after `--`: `eval ...`, `collect ...` or `rollouts ...` with its own flags, but not
    /// --out, --num-shards, --shard-index or --threads (the cluster sets them).
    #[arg(last = true, required = true, num_args = 1..)]
    pub(crate) stage: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct SlurmArgs {
    #[command(flatten)]
    pub(crate) common: ClusterArgs,
    /// Partition (`#SBATCH --partition`; default: the cluster's).
    #[arg(long)]
    pub(crate) partition: Option<String>,
    /// Time limit per shard (`#SBATCH --time`, e.g. 02:00:00).
    #[arg(long)]
    pub(crate) time: Option<String>,
    /// Memory per shard (`#SBATCH --mem`, e.g. 8G).
    #[arg(long)]
    pub(crate) mem: Option<String>,
}

#[derive(clap::Args, Debug)]
pub struct K8sArgs {
    #[command(flatten)]
    pub(crate) common: ClusterArgs,
    /// Container image with embodirsi (and its scenes) installed.
    #[arg(long)]
    pub(crate) image: String,
    /// PersistentVolumeClaim shared by the shards and the merge (ReadWriteMany), mounted
    /// at --mount; --out must lie under it.
    #[arg(long)]
    pub(crate) claim: String,
    /// Where the claim is mounted in the containers.
    #[arg(long, default_value = "/data")]
    pub(crate) mount: PathBuf,
    /// Job name (lowercase letters, digits and '-'); default embodirsi-<stage>.
    #[arg(long)]
    pub(crate) name: Option<String>,
    /// Memory per shard (resources.requests and limits, e.g. 8Gi).
    #[arg(long, default_value = "8Gi")]
    pub(crate) mem: String,
    /// Folder on this machine the manifests and submit.sh are written to (--out is the
    /// containers' path).
    #[arg(long)]
    pub(crate) manifests: PathBuf,
}

/// Which stage, and how its shards are joined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    Eval,
    Collect,
    Rollouts,
}

impl Stage {
    fn name(self) -> &'static str {
        match self {
            Stage::Eval => "eval",
            Stage::Collect => "collect",
            Stage::Rollouts => "rollouts",
        }
    }

    /// The merge command's arguments: the shards in shard order (a collection's merge
    /// order is its episode order).
    fn merge(self, out: &str, shards: u32) -> Vec<String> {
        let mut args: Vec<String> = match self {
            Stage::Eval => vec!["report".into(), "merge-shards".into()],
            Stage::Collect => vec!["dataset".into(), "merge".into()],
            Stage::Rollouts => vec!["merge-rollouts".into()],
        };
        args.extend(["--out".into(), format!("{out}/merged")]);
        args.extend((0..shards).map(|i| format!("{out}/shard-{i}")));
        args
    }
}

/// Checks the stage with the command line's own parser, as shard 0 would run it.
fn check_stage(common: &ClusterArgs, out: &str) -> Result<Stage> {
    let stage = match common.stage.first().map(String::as_str) {
        Some("eval") => Stage::Eval,
        Some("collect") => Stage::Collect,
        Some("rollouts") => Stage::Rollouts,
        Some(other) => bail!("the stage {other:?}: expected `eval ...`, `collect ...` or `rollouts ...` after --"),
        None => bail!("no stage after --"),
    };
    for flag in ["--out", "--num-shards", "--shard-index", "--threads"] {
        if common.stage.iter().any(|a| a == flag || a.starts_with(&format!("{flag}="))) {
            bail!("the stage's {flag}: the cluster sets it; leave it out");
        }
    }
    let mut args = vec!["embodirsi".to_string()];
    args.extend(shard_args(common, out, "0"));
    args.extend(["--shard-index".into(), "0".into()]);
    let parsed = crate::Cli::try_parse_from(&args).map_err(|e| anyhow::anyhow!("the stage after --: {e}"))?;
    if let crate::Command::Collect(c) = &parsed.command {
        let scene = sim_twin::Scene::load(&c.scene).context("the stage's --scene")?;
        let tasks = if c.task.is_some() { 1 } else { scene.spec.tasks.len() };
        if common.shards as usize > tasks {
            bail!(
                "--shards {}: a collection shards by subtask and this one has {tasks}; ask for at most {tasks}",
                common.shards
            );
        }
    }
    Ok(stage)
}

/// One shard's command line after the binary: the stage with the cluster's flags.
fn shard_args(common: &ClusterArgs, out: &str, index: &str) -> Vec<String> {
    let mut args = common.stage.clone();
    args.extend(["--threads".into(), common.cpus.to_string(), "--num-shards".into(), common.shards.to_string()]);
    args.extend(["--out".into(), format!("{out}/shard-{index}")]);
    args
}

/// `s` quoted for bash: single quotes, each `'` closed, escaped and reopened.
fn quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// A command line for bash, the shard index left to the shell (`$VAR`).
fn command_line(exe: &str, args: &[String], index_var: &str) -> String {
    let mut line = quote(exe);
    for a in args {
        line.push(' ');
        match a.split_once("{INDEX}") {
            Some((head, tail)) => {
                let _ = write!(
                    line,
                    "{}\"${{{index_var}}}\"{}",
                    quote(head),
                    if tail.is_empty() { String::new() } else { quote(tail) }
                );
            }
            None => line.push_str(&quote(a)),
        }
    }
    line
}

fn absolute(out: &Path) -> Result<String> {
    std::fs::create_dir_all(out.join("logs")).with_context(|| format!("--out {}", out.display()))?;
    let abs = std::fs::canonicalize(out).with_context(|| format!("--out {}", out.display()))?;
    abs.to_str().map(str::to_string).context("--out: the path is not UTF-8")
}

fn exe(common: &ClusterArgs) -> Result<String> {
    match &common.exe {
        Some(e) => Ok(e.clone()),
        None => {
            let me = std::env::current_exe().context("the path of this binary")?;
            me.to_str().map(str::to_string).context("this binary's path is not UTF-8")
        }
    }
}

fn write_script(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755))
        .with_context(|| format!("chmod {}", path.display()))
}

pub fn cluster(which: &ClusterCmd) -> Result<bool> {
    match which {
        ClusterCmd::Slurm(args) => slurm(args),
        ClusterCmd::K8s(args) => k8s(args),
    }
}

fn slurm(args: &SlurmArgs) -> Result<bool> {
    let common = &args.common;
    // Checked before any folder is made.
    if common.out.to_str().is_some_and(|o| o.chars().any(char::is_whitespace)) {
        bail!("--out {}: #SBATCH directives cannot hold a path with spaces", common.out.display());
    }
    let stage = check_stage(common, &common.out.display().to_string())?;
    let out = absolute(&common.out)?;
    let exe = exe(common)?;
    let name = format!("embodirsi-{}", stage.name());
    let mut head = String::from("#!/bin/bash\n");
    let mut directive = |text: String| {
        let _ = writeln!(head, "#SBATCH {text}");
    };
    directive(format!("--job-name={name}"));
    directive(format!("--array=0-{}", common.shards - 1));
    directive(format!("--cpus-per-task={}", common.cpus));
    directive(format!("--output={out}/logs/shard-%a.log"));
    for (flag, value) in [("partition", &args.partition), ("time", &args.time), ("mem", &args.mem)] {
        if let Some(v) = value {
            directive(format!("--{flag}={v}"));
        }
    }
    let shard = command_line(&exe, &shard_args(common, &out, "{INDEX}"), "SLURM_ARRAY_TASK_ID");
    let shards = format!(
        "{head}# Written by `embodirsi cluster slurm`: shard $SLURM_ARRAY_TASK_ID of {n} (embodirsi reads\n\
         # the index from SLURM_ARRAY_TASK_ID). Rerun a failed shard K alone: sbatch --array=K shards.sbatch\n\
         set -euo pipefail\nexec {shard}\n",
        n = common.shards
    );
    let merge_line = command_line(&exe, &stage.merge(&out, common.shards), "");
    let mut merge = format!(
        "#!/bin/bash\n#SBATCH --job-name={name}-merge\n#SBATCH --cpus-per-task=1\n#SBATCH --output={out}/logs/merge.log\n"
    );
    if let Some(p) = &args.partition {
        let _ = writeln!(merge, "#SBATCH --partition={p}");
    }
    let _ = write!(
        merge,
        "# Written by `embodirsi cluster slurm`: joins the {} shards.\nset -euo pipefail\nexec {merge_line}\n",
        common.shards
    );
    let submit = "#!/bin/bash\n# Submits the shards and, after all of them succeed, the merge.\nset -euo pipefail\n\
                  cd \"$(dirname \"$0\")\"\n\
                  shards=$(sbatch --parsable shards.sbatch)\n\
                  shards=${shards%%;*}\n\
                  merge=$(sbatch --parsable --dependency=afterok:\"$shards\" merge.sbatch)\n\
                  merge=${merge%%;*}\n\
                  echo \"shards: job $shards; merge: job $merge (after every shard succeeds)\"\n";
    let dir = Path::new(&out);
    write_script(&dir.join("shards.sbatch"), &shards)?;
    write_script(&dir.join("merge.sbatch"), &merge)?;
    write_script(&dir.join("submit.sh"), submit)?;
    emit(&format!(
        "{out}/submit.sh submits {} shards of `{}` and their merge into {out}/merged",
        common.shards,
        stage.name()
    ));
    Ok(true)
}

/// `name` as a Kubernetes object name: lowercase letters, digits and '-'.
fn k8s_name(name: &str) -> Result<String> {
    let ok = !name.is_empty()
        && name.len() <= 52
        && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
        && !name.starts_with('-')
        && !name.ends_with('-');
    if !ok {
        bail!("--name {name:?}: expected 1..=52 lowercase letters, digits and '-', not at either end");
    }
    Ok(name.to_string())
}

fn k8s(args: &K8sArgs) -> Result<bool> {
    let common = &args.common;
    // In the containers --out is a path on the claim: it is written as given.
    let out = common.out.to_str().context("--out: the path is not UTF-8")?.trim_end_matches('/').to_string();
    if !common.out.is_absolute() || !common.out.starts_with(&args.mount) {
        bail!("--out {out}: in the containers it must be an absolute path under --mount {}", args.mount.display());
    }
    let mount = args.mount.to_str().context("--mount: the path is not UTF-8")?;
    let stage = check_stage(common, &out)?;
    let exe = common.exe.clone().unwrap_or_else(|| "embodirsi".into());
    let name = k8s_name(args.name.as_deref().unwrap_or(&format!("embodirsi-{}", stage.name())))?;
    let shard = command_line(&exe, &shard_args(common, &out, "{INDEX}"), "JOB_COMPLETION_INDEX");
    let merge = command_line(&exe, &stage.merge(&out, common.shards), "");
    let container = |job: &str, command: &str, cpus: u32| {
        serde_json::json!({
            "name": job,
            "image": args.image,
            "command": ["bash", "-c", format!("set -euo pipefail; mkdir -p {}; exec {command}", quote(&out))],
            "resources": {
                "requests": {"cpu": cpus.to_string(), "memory": args.mem},
                "limits": {"cpu": cpus.to_string(), "memory": args.mem},
            },
            "volumeMounts": [{"name": "work", "mountPath": mount}],
        })
    };
    let job = |job: &str, command: &str, cpus: u32, indexed: bool| {
        let mut spec = serde_json::json!({
            "backoffLimit": 0,
            "template": {"spec": {
                "restartPolicy": "Never",
                "containers": [container(job, command, cpus)],
                "volumes": [{"name": "work", "persistentVolumeClaim": {"claimName": args.claim}}],
            }},
        });
        if indexed {
            spec["completionMode"] = "Indexed".into();
            spec["completions"] = common.shards.into();
            spec["parallelism"] = common.shards.into();
            // A shard that fails is retried alone, up to twice, before the Job fails.
            spec["backoffLimitPerIndex"] = 2.into();
            spec.as_object_mut().map(|m| m.remove("backoffLimit"));
        }
        serde_json::json!({
            "apiVersion": "batch/v1",
            "kind": "Job",
            "metadata": {"name": job, "labels": {"app.kubernetes.io/part-of": "embodirsi"}},
            "spec": spec,
        })
    };
    let merge_name = format!("{name}-merge");
    let dir = args.manifests.as_path();
    std::fs::create_dir_all(dir).with_context(|| format!("--manifests {}", dir.display()))?;
    // JSON is YAML: kubectl reads these as they are.
    let shards_yaml = serde_json::to_string_pretty(&job(&name, &shard, common.cpus, true))?;
    let merge_yaml = serde_json::to_string_pretty(&job(&merge_name, &merge, 1, false))?;
    std::fs::write(dir.join("shards.yaml"), shards_yaml + "\n")?;
    std::fs::write(dir.join("merge.yaml"), merge_yaml + "\n")?;
    let submit = format!(
        "#!/bin/bash\n# Runs the shards, waits for all of them, then the merge.\nset -euo pipefail\ncd \"$(dirname \"$0\")\"\n\
         kubectl apply -f shards.yaml\n\
         kubectl wait --for=condition=complete --timeout=168h job/{name}\n\
         kubectl apply -f merge.yaml\n\
         kubectl wait --for=condition=complete --timeout=24h job/{merge_name}\n\
         echo \"merged into {out}/merged\"\n"
    );
    write_script(&dir.join("submit.sh"), &submit)?;
    emit(&format!(
        "{}/submit.sh runs {} shards of `{}` as job/{name}, then job/{merge_name}",
        dir.display(),
        common.shards,
        stage.name()
    ));
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_are_quoted_for_bash_and_the_index_left_to_it() {
        assert_eq!(quote("s3"), "s3");
        assert_eq!(quote("it's a dir"), "'it'\\''s a dir'");
        let line = command_line("/bin/e", &["--out".into(), "/w/shard-{INDEX}".into()], "SLURM_ARRAY_TASK_ID");
        assert_eq!(line, "/bin/e --out /w/shard-\"${SLURM_ARRAY_TASK_ID}\"");
    }
}
