//! `vbpr sweep --emit slurm`: the same runs as sbatch arrays.

use super::listing::{RunKind, SweepRun};
use anyhow::Result;
use std::path::{Path, PathBuf};

fn shell_quote(s: &str) -> String {
    if s.chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_./:,+=".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The shell command of a run, with `vbpr` the given program.
pub fn command_line(program: &str, run: &SweepRun) -> String {
    std::iter::once(program.to_string())
        .chain(run.args.iter().map(|a| shell_quote(a)))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Write sbatch arrays: `pretrain.txt`/`train.txt` (one command per line), `pretrain.sbatch`,
/// `train.sbatch` (one array task per line) and `submit.sh`, which submits the training array
/// to start after the pretraining array succeeded.
pub fn emit_slurm(runs: &[SweepRun], out: &Path, program: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out)?;
    let mut written = Vec::new();
    for (kind, name) in [(RunKind::Pretrain, "pretrain"), (RunKind::Train, "train")] {
        let lines: Vec<String> = runs
            .iter()
            .filter(|r| r.kind() == kind)
            .map(|r| command_line(program, r))
            .collect();
        if lines.is_empty() {
            continue;
        }
        let list = out.join(format!("{name}.txt"));
        std::fs::write(&list, lines.join("\n") + "\n")?;
        let script = format!(
            "#!/bin/bash\n#SBATCH --job-name=vbpr-{name}\n#SBATCH --array=0-{}\n#SBATCH --output={}/slurm-{name}-%a.out\n# One vbpr run per array task; the same command `vbpr sweep` runs locally.\nset -euo pipefail\ncmd=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})\necho \"$cmd\"\neval \"$cmd\"\n",
            lines.len() - 1,
            out.display(),
            list.display()
        );
        let path = out.join(format!("{name}.sbatch"));
        std::fs::write(&path, script)?;
        written.push(list);
        written.push(path);
    }
    let has_pretrain = runs.iter().any(|r| r.kind() == RunKind::Pretrain);
    let submit = if has_pretrain {
        format!("#!/bin/bash\nset -euo pipefail\npre=$(sbatch --parsable {0}/pretrain.sbatch)\nsbatch --dependency=afterok:$pre {0}/train.sbatch\n", out.display())
    } else {
        format!(
            "#!/bin/bash\nset -euo pipefail\nsbatch {}/train.sbatch\n",
            out.display()
        )
    };
    let path = out.join("submit.sh");
    std::fs::write(&path, submit)?;
    written.push(path);
    Ok(written)
}
