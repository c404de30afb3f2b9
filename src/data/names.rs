//! Dataset names → directories of shard files, following V-D4RL's layout (see datasets.md).

use anyhow::{bail, Context, Result};

fn level_names() -> String {
    Level::ALL.map(Level::name).join(", ")
}
use std::path::{Path, PathBuf};

/// Tasks V-D4RL ships, by their dm_control `domain_task` name.
pub const TASKS: [&str; 3] = ["cheetah_run", "walker_walk", "humanoid_walk"];
/// A V-D4RL behaviour level of the main datasets, as `vbpr collect --level` takes it
/// (`medium_replay` is called "mixed" in the paper).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Level {
    Random,
    MediumReplay,
    Medium,
    MediumExpert,
    Expert,
}

impl Level {
    pub const ALL: [Level; 5] = [
        Self::Random,
        Self::MediumReplay,
        Self::Medium,
        Self::MediumExpert,
        Self::Expert,
    ];

    /// The one named `name` in dataset names (`medium_expert`).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.name() == name)
    }

    /// The name in dataset names and directories (`medium_expert`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::MediumReplay => "medium_replay",
            Self::Medium => "medium",
            Self::MediumExpert => "medium_expert",
            Self::Expert => "expert",
        }
    }
}

impl std::fmt::Display for Level {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A distraction level: of the distracting datasets' names, and of the env's distractions
/// (V-D4RL's scale 0.1 / 0.2 / 0.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DistractionLevel {
    Easy,
    Medium,
    Hard,
}

impl DistractionLevel {
    pub const ALL: [DistractionLevel; 3] = [Self::Easy, Self::Medium, Self::Hard];
    pub fn name(self) -> &'static str {
        match self {
            Self::Easy => "easy",
            Self::Medium => "medium",
            Self::Hard => "hard",
        }
    }
    pub fn scale(self) -> f64 {
        match self {
            Self::Easy => 0.1,
            Self::Medium => 0.2,
            Self::Hard => 0.3,
        }
    }
    /// V-D4RL's fixed seed for `train:<level>`: `int.from_bytes(f'{level}_0'.encode(), 'little') % 2**31`.
    pub fn fixed_seed(self) -> u64 {
        let bytes = format!("{}_0", self.name()).into_bytes();
        // Little-endian integer of the bytes, reduced mod 2^31 — only the low 31 bits matter.
        let mut low: u64 = 0;
        for (i, b) in bytes.iter().enumerate().take(4) {
            low |= (*b as u64) << (8 * i);
        }
        low % (1 << 31)
    }
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "easy" => Self::Easy,
            "medium" => Self::Medium,
            "hard" => Self::Hard,
            other => bail!("unknown distraction level '{other}': expected easy, medium or hard"),
        })
    }
}

/// On-disk format of a dataset's shards.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ShardFormat {
    /// 84px: HDF5 files, each a concatenation of 501-row episodes (DrQ+BC's format).
    Hdf5,
    /// 64px: one `.npz` per episode (Offline DV2's format).
    Npz,
}

impl ShardFormat {
    pub fn extensions(self) -> &'static [&'static str] {
        match self {
            ShardFormat::Hdf5 => &["hdf5", "h5"],
            ShardFormat::Npz => &["npz"],
        }
    }
}

/// A resolved dataset: where its shards are and what task it was recorded on.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DatasetSpec {
    /// The name the user gave (or the directory, for a direct path).
    pub name: String,
    pub dir: PathBuf,
    pub format: ShardFormat,
    /// dm_control task, e.g. `cheetah_run`, when the name or path says it.
    pub task: Option<String>,
    /// Sorted shard files.
    pub files: Vec<PathBuf>,
}

/// The data root: `--data-dir`, else `$VBPR_DATA_DIR`, else `./vd4rl_data`.
pub fn data_root(flag: Option<&Path>) -> PathBuf {
    if let Some(dir) = flag {
        return dir.to_path_buf();
    }
    match std::env::var_os("VBPR_DATA_DIR") {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => PathBuf::from("vd4rl_data"),
    }
}

/// The relative directory and task a dataset name stands for.
///
/// - `cheetah_run_medium_expert` → `main/cheetah_run/medium_expert/84px` (HDF5)
/// - `cheetah_run_medium_expert_64px` → `main/cheetah_run/medium_expert/64px` (npz)
/// - `distracting_cheetah_medium_expert_easy` → `distracting/cheetah_medium_expert/84px/easy`
/// - `distracting_walker_walk_random_hard_64px` → `distracting/walker_walk_random/64px/hard`
pub fn name_to_relative(name: &str) -> Result<(PathBuf, ShardFormat, String)> {
    let (stem, format, px) = match name.strip_suffix("_64px") {
        Some(stem) => (stem, ShardFormat::Npz, "64px"),
        None => (
            name.strip_suffix("_84px").unwrap_or(name),
            ShardFormat::Hdf5,
            "84px",
        ),
    };
    if let Some(rest) = stem.strip_prefix("distracting_") {
        let Some((set, level)) = rest.rsplit_once('_') else {
            bail!("dataset '{name}': expected distracting_<set>_<easy|medium|hard>");
        };
        if DistractionLevel::parse(level).is_err() {
            bail!("dataset '{name}': distraction level '{level}' is not one of easy, medium, hard");
        }
        let task = task_of_prefix(set)
            .with_context(|| format!("dataset '{name}': no task matches set '{set}'"))?;
        let rel = Path::new("distracting").join(set).join(px).join(level);
        return Ok((rel, format, task.to_string()));
    }
    for task in TASKS {
        if let Some(level) = stem.strip_prefix(task).and_then(|r| r.strip_prefix('_')) {
            if Level::parse(level).is_some() {
                let rel = Path::new("main").join(task).join(level).join(px);
                return Ok((rel, format, task.to_string()));
            }
            bail!(
                "dataset '{name}': level '{level}' is not one of {}",
                level_names()
            );
        }
    }
    bail!(
        "unknown dataset '{name}': expected <task>_<level>[_64px] with task one of {} \
         and level one of {}, distracting_<set>_<level>, or a directory path (V-D4RL pixels); \
         or on state a D4RL name like halfcheetah-medium-expert-v2 or a Minari id like \
         mujoco/halfcheetah/expert-v0 (see datasets.md)",
        TASKS.join(", "),
        level_names()
    )
}

/// The dataset name of a V-D4RL folder (the inverse of [`name_to_relative`]):
/// `main/cheetah_run/medium_expert/84px` → `cheetah_run_medium_expert`,
/// `distracting/walker_walk_random/64px/hard` → `distracting_walker_walk_random_hard_64px`;
/// `None` for a folder no name stands for (V-D4RL's `multitask/…`).
pub fn relative_to_name(rel: &str) -> Option<String> {
    let parts: Vec<&str> = rel.trim_matches('/').split('/').collect();
    let suffix = |px: &str| match px {
        "84px" => Some(""),
        "64px" => Some("_64px"),
        _ => None,
    };
    let name = match parts.as_slice() {
        ["main", task, level, px] if TASKS.contains(task) && Level::parse(level).is_some() => {
            format!("{task}_{level}{}", suffix(px)?)
        }
        ["distracting", set, px, level]
            if DistractionLevel::parse(level).is_ok() && task_of_prefix(set).is_some() =>
        {
            format!("distracting_{set}_{level}{}", suffix(px)?)
        }
        _ => return None,
    };
    Some(name)
}

fn task_of_prefix(set: &str) -> Option<&'static str> {
    TASKS
        .iter()
        .copied()
        .find(|t| set.starts_with(t) || set.starts_with(t.split('_').next().unwrap_or(t)))
}

/// Resolve a dataset name (or a directory given directly) to its sorted shard files.
pub fn resolve_dataset(name: &str, data_dir: Option<&Path>) -> Result<DatasetSpec> {
    let direct = Path::new(name);
    let looks_like_path = name.contains('/') || name.starts_with('.') || direct.is_dir();
    let (dir, format, task) = if looks_like_path {
        if !direct.is_dir() {
            bail!("{}: dataset directory does not exist", direct.display());
        }
        let format = detect_format(direct)?;
        let task = direct
            .components()
            .filter_map(|c| c.as_os_str().to_str())
            .find_map(task_of_prefix)
            .map(str::to_string);
        (direct.to_path_buf(), format, task)
    } else {
        let (rel, format, task) = name_to_relative(name)?;
        let root = data_root(data_dir);
        let dir = root.join(rel);
        if !dir.is_dir() {
            let fetch = match data_dir {
                Some(d) => format!("vbpr download --dataset {name} --data-dir {}", d.display()),
                None => format!("vbpr download --dataset {name}"),
            };
            bail!(
                "{}: dataset directory for '{name}' does not exist (data root {}; set --data-dir or \
                 $VBPR_DATA_DIR, see datasets.md); `{fetch}` fetches it from the hub's V-D4RL mirror",
                dir.display(),
                root.display()
            );
        }
        // The name fixes the format; files of the other one beside them are still an error.
        formats_present(&dir)?;
        (dir, format, Some(task))
    };
    let files = list_shards(&dir, format)?;
    if files.is_empty() {
        bail!(
            "{}: no shard files (*.{}) in the dataset directory",
            dir.display(),
            format.extensions().join(", *.")
        );
    }
    Ok(DatasetSpec {
        name: name.to_string(),
        dir,
        format,
        task,
        files,
    })
}

/// The shard formats present in `dir` (HDF5, npz). A folder holding both is an error: which
/// files are the dataset is not for vbpr to guess.
fn formats_present(dir: &Path) -> Result<(bool, bool)> {
    let (hdf5, npz) = (
        list_shards(dir, ShardFormat::Hdf5)?.len(),
        list_shards(dir, ShardFormat::Npz)?.len(),
    );
    if hdf5 > 0 && npz > 0 {
        bail!(
            "{}: holds both HDF5 ({hdf5} files) and npz ({npz} files) shards; keep one format per dataset directory",
            dir.display()
        );
    }
    Ok((hdf5 > 0, npz > 0))
}

/// The one shard format in `dir`.
fn detect_format(dir: &Path) -> Result<ShardFormat> {
    match formats_present(dir)? {
        (true, _) => Ok(ShardFormat::Hdf5),
        (_, true) => Ok(ShardFormat::Npz),
        _ => bail!(
            "{}: no shard files (*.hdf5, *.h5 or *.npz) in the dataset directory",
            dir.display()
        ),
    }
}

/// Shards of `format` directly inside `dir`, in natural name order (`2_…` before `10_…`), so
/// that an episode cut across shards by V-D4RL's `split_hdf5_shards.py` reads in row order
/// (V-D4RL's own loader sorts by plain string order and skips the cut shards).
pub fn list_shards(dir: &Path, format: ShardFormat) -> Result<Vec<PathBuf>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .path();
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        if path.is_file() && format.extensions().contains(&ext) {
            files.push(path);
        }
    }
    files.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    Ok(files)
}

/// Compare names with runs of digits taken as numbers: "2_a" < "10_a", "a9" < "a10".
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    fn chunks(s: &str) -> Vec<(bool, &str)> {
        let mut out = Vec::new();
        let mut rest = s;
        while let Some(c) = rest.chars().next() {
            let digit = c.is_ascii_digit();
            let end = rest
                .find(|ch: char| ch.is_ascii_digit() != digit)
                .unwrap_or(rest.len());
            out.push((digit, &rest[..end]));
            rest = &rest[end..];
        }
        out
    }
    let (ca, cb) = (chunks(a), chunks(b));
    for ((da, sa), (db, sb)) in ca.iter().zip(&cb) {
        let ord = if *da && *db {
            let (ta, tb) = (sa.trim_start_matches('0'), sb.trim_start_matches('0'));
            ta.len()
                .cmp(&tb.len())
                .then(ta.cmp(tb))
                .then(sa.len().cmp(&sb.len()))
        } else {
            sa.cmp(sb)
        };
        if ord != std::cmp::Ordering::Equal {
            return ord;
        }
    }
    ca.len().cmp(&cb.len())
}

// ---------------------------------------------------------------------------------------------
// Distractions (V-D4RL's semantics; how the env server is asked for one: env/distraction.rs)
// ---------------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DistractionKind {
    Color,
    Camera,
    Background,
}

impl DistractionKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Color => "color",
            Self::Camera => "camera",
            Self::Background => "background",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum DistractionMode {
    None,
    Train(DistractionLevel),
    Test(DistractionLevel),
}

/// A parsed `--distraction` item: `none`, `train:<level>`, `test:<level>`, optionally
/// `:<kinds>` with kinds joined by `+` (e.g. `train:easy:color+camera`). Without kinds, all three.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Distraction {
    pub mode: DistractionMode,
    pub kinds: Vec<DistractionKind>,
}

impl Distraction {
    pub fn none() -> Self {
        Distraction {
            mode: DistractionMode::None,
            kinds: Vec::new(),
        }
    }

    pub fn parse(s: &str) -> Result<Self> {
        let parts: Vec<&str> = s.split(':').collect();
        let (mode, kinds) = match parts[..] {
            ["none"] => return Ok(Self::none()),
            [m, level] => (m, (m, level, None)),
            [m, level, kinds] => (m, (m, level, Some(kinds))),
            _ => bail!("distraction '{s}': expected none, train:<level> or test:<level>[:color+camera+background]"),
        };
        let (_, level, kinds) = kinds;
        let level = DistractionLevel::parse(level)?;
        let mode = match mode {
            "train" => DistractionMode::Train(level),
            "test" => DistractionMode::Test(level),
            other => bail!("distraction '{s}': mode '{other}' is not none, train or test"),
        };
        let kinds = match kinds {
            None => vec![
                DistractionKind::Color,
                DistractionKind::Camera,
                DistractionKind::Background,
            ],
            Some(list) => {
                let mut out = Vec::new();
                for k in list.split('+') {
                    out.push(match k {
                        "color" | "colour" => DistractionKind::Color,
                        "camera" => DistractionKind::Camera,
                        "background" => DistractionKind::Background,
                        other => bail!(
                            "distraction '{s}': unknown kind '{other}' (color, camera, background)"
                        ),
                    });
                }
                out.sort();
                out.dedup();
                out
            }
        };
        Ok(Distraction { mode, kinds })
    }

    /// A comma-separated list of distractions.
    pub fn parse_list(s: &str) -> Result<Vec<Self>> {
        s.split(',')
            .filter(|p| !p.is_empty())
            .map(Self::parse)
            .collect()
    }

    pub fn level(&self) -> Option<DistractionLevel> {
        match self.mode {
            DistractionMode::None => None,
            DistractionMode::Train(l) | DistractionMode::Test(l) => Some(l),
        }
    }

    pub fn needs_backgrounds(&self) -> bool {
        self.mode != DistractionMode::None && self.kinds.contains(&DistractionKind::Background)
    }

    /// `none`, `train`, `test` — the mode's name without the level.
    pub fn mode_name(&self) -> &'static str {
        match self.mode {
            DistractionMode::None => "none",
            DistractionMode::Train(_) => "train",
            DistractionMode::Test(_) => "test",
        }
    }

    /// The canonical label, e.g. `train:easy` or `test:hard:color+camera`.
    pub fn label(&self) -> String {
        match self.level() {
            None => "none".into(),
            Some(l) => {
                let all = self.kinds.len() == 3;
                let kinds: Vec<&str> = self.kinds.iter().map(|k| k.name()).collect();
                if all {
                    format!("{}:{}", self.mode_name(), l.name())
                } else {
                    format!("{}:{}:{}", self.mode_name(), l.name(), kinds.join("+"))
                }
            }
        }
    }
}

impl std::str::FromStr for Distraction {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

impl std::fmt::Display for Distraction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.label())
    }
}

/// Configs and results hold a distraction as its label (`none`, `train:easy`, …).
impl serde::Serialize for Distraction {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.label())
    }
}

impl<'de> serde::Deserialize<'de> for Distraction {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let label = String::deserialize(d)?;
        Self::parse(&label).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod distraction_serde_tests {
    use super::Distraction;

    /// In a config a distraction is its label: read back typed (canonicalised), written as the
    /// label, and a bad one is an error that names it.
    #[test]
    fn distractions_read_and_write_as_labels() {
        let v: Vec<Distraction> =
            serde_json::from_str(r#"["none", "train:easy:camera+colour", "test:hard"]"#).unwrap();
        assert_eq!(v[1].label(), "train:easy:color+camera");
        assert_eq!(
            serde_json::to_string(&v).unwrap(),
            r#"["none","train:easy:color+camera","test:hard"]"#
        );
        let err = serde_json::from_str::<Distraction>(r#""train:extreme""#).unwrap_err();
        assert!(err.to_string().contains("extreme"), "{err}");
    }
}
