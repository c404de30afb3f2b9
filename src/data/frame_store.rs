//! The frame store: every frame of a dataset once, as uint8, in one contiguous block, plus the
//! per-row actions, rewards and discounts. Samples are built on demand with V-D4RL's indexing:
//! a sample at row `i` has obs = frames `i−3..i−1` (stacked to 9 channels, the episode start
//! padded with its first frame), action = `action[i]`, reward = Σ_k γ^k r[i+k] over n steps,
//! next obs = frames `i+n−3..i+n−1`, discount = γ^n (times the rows' own discounts). A sample
//! never crosses an episode end, and the reset row (no action) is never a sample row.

use super::augment::{random_shift_cpu, Shift};
use super::names::ShardFormat;
use super::shard::ShardRows;
use super::{hdf5_shard, npz_episode};
use anyhow::{bail, Result};
use rand::Rng;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How samples are formed.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StoreOptions {
    pub frame_stack: usize,
    pub nstep: usize,
    pub gamma: f32,
}

impl Default for StoreOptions {
    fn default() -> Self {
        StoreOptions {
            frame_stack: 3,
            nstep: 3,
            gamma: 0.99,
        }
    }
}

/// Which frames a batch carries: none (cached features), the observations (BPR, BC) or both
/// observations and next observations (the critic's TD target).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Frames {
    None,
    Obs,
    ObsAndNext,
}

/// One episode's rows in the store.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Episode {
    pub start: usize,
    pub len: usize,
    pub shard: usize,
}

/// A batch of samples as raw bytes and floats, ready to become tensors.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    pub size: usize,
    /// (B, 3·frame_stack, H, W) uint8.
    pub obs: Vec<u8>,
    pub next_obs: Vec<u8>,
    /// (B, A).
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub discount: Vec<f32>,
    /// Store rows the samples were taken at.
    pub rows: Vec<usize>,
}

/// What loading did, for the user.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LoadReport {
    pub shards: usize,
    pub episodes: usize,
    pub rows: usize,
    pub transitions: usize,
    pub frame_bytes: usize,
    pub total_bytes: usize,
    pub seconds: f64,
}

impl std::fmt::Display for LoadReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "loaded {} transitions ({} episodes, {} rows) from {} shard(s) in {:.2} s; memory {} (frames {})",
            self.transitions,
            self.episodes,
            self.rows,
            self.shards,
            self.seconds,
            human_bytes(self.total_bytes),
            human_bytes(self.frame_bytes)
        )
    }
}

pub use super::memory::human_bytes;

pub struct FrameStore {
    frames: Vec<u8>,
    frame_shape: [usize; 3],
    action_dim: usize,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    discounts: Vec<f32>,
    episodes: Vec<Episode>,
    /// (row, episode index) of every row a sample may start at.
    samples: Vec<(usize, usize)>,
    shards: Vec<PathBuf>,
    /// First store row of each shard.
    shard_starts: Vec<usize>,
    options: StoreOptions,
}

impl FrameStore {
    /// Load shards in parallel, straight into one frame block.
    pub fn load(
        files: &[PathBuf],
        format: ShardFormat,
        options: StoreOptions,
    ) -> Result<(Self, LoadReport)> {
        let t0 = Instant::now();
        if options.frame_stack == 0 || options.nstep == 0 {
            bail!("frame_stack and nstep must be at least 1");
        }
        let inspect = |p: &PathBuf| match format {
            ShardFormat::Hdf5 => hdf5_shard::inspect(p),
            ShardFormat::Npz => npz_episode::inspect(p),
        };
        let shards: Vec<ShardRows> = files.par_iter().map(inspect).collect::<Result<_>>()?;
        let Some(first) = shards.first() else {
            bail!("no shard files to load")
        };
        for s in &shards {
            if s.frame_shape != first.frame_shape || s.action_dim != first.action_dim {
                bail!(
                    "{}: frames {:?} and action dim {} differ from {} (frames {:?}, action dim {})",
                    s.path.display(),
                    s.frame_shape,
                    s.action_dim,
                    first.path.display(),
                    first.frame_shape,
                    first.action_dim
                );
            }
        }
        let frame_bytes = first.frame_bytes();
        let total_rows: usize = shards.iter().map(|s| s.rows).sum();
        // Frames, per-row actions/rewards/discounts, the sample table: known from the headers.
        let needed = total_rows * (frame_bytes + 4 * first.action_dim + 8 + 16);
        let dir = first.path.parent().unwrap_or(&first.path);
        super::memory::check(
            &dir.display().to_string(),
            needed as u64,
            &format!(
                "{total_rows} rows of {:?} uint8 frames in {} shards",
                first.frame_shape,
                shards.len()
            ),
        )?;
        let mut frames = vec![0u8; total_rows * frame_bytes];
        {
            let mut slices = Vec::with_capacity(shards.len());
            let mut rest = frames.as_mut_slice();
            for s in &shards {
                let (head, tail) = rest.split_at_mut(s.rows * frame_bytes);
                slices.push(head);
                rest = tail;
            }
            shards.par_iter().zip(slices.into_par_iter()).try_for_each(
                |(s, out)| match format {
                    ShardFormat::Hdf5 => hdf5_shard::read_frames(s, out),
                    ShardFormat::Npz => npz_episode::read_frames(s, out),
                },
            )?;
        }
        let store = Self::from_shards(shards, frames, options)?;
        let report = store.report(t0.elapsed().as_secs_f64());
        Ok((store, report))
    }

    /// Assemble a store from inspected shards and their frames (in shard order).
    pub fn from_shards(
        shards: Vec<ShardRows>,
        frames: Vec<u8>,
        options: StoreOptions,
    ) -> Result<Self> {
        let Some(first) = shards.first() else {
            bail!("no shards")
        };
        let frame_shape = first.frame_shape;
        let action_dim = first.action_dim;
        let mut store = FrameStore {
            frames,
            frame_shape,
            action_dim,
            actions: Vec::new(),
            rewards: Vec::new(),
            discounts: Vec::new(),
            episodes: Vec::new(),
            samples: Vec::new(),
            shards: Vec::new(),
            shard_starts: Vec::new(),
            options,
        };
        let mut base = 0;
        // An episode cut at the end of the previous shard: (first store row, its shard).
        let mut open: Option<(usize, usize)> = None;
        for (k, s) in shards.into_iter().enumerate() {
            store.shard_starts.push(base);
            store.actions.extend_from_slice(&s.actions);
            store.rewards.extend_from_slice(&s.rewards);
            store.discounts.extend_from_slice(&s.discounts);
            let seg = &s.segments;
            let whole_file_continues = seg.leading_rows == s.rows && !seg.leading_closed;
            match (open.take(), seg.leading_rows) {
                (Some((start, shard)), n) if n > 0 && seg.leading_closed => {
                    store.episodes.push(Episode {
                        start,
                        len: base + n - start,
                        shard,
                    })
                }
                (Some(cut), _) if whole_file_continues => open = Some(cut),
                (Some((start, shard)), _) => bail!(
                    "{}: episode starting at row {} has no last row (the next shard {} starts a new episode)",
                    store.shards[shard].display(),
                    start - store.shard_starts[shard],
                    s.path.display()
                ),
                (None, 0) => {}
                (None, n) => eprintln!(
                    "warning: {}: skipping its first {n} rows: they continue an episode that no \
                     earlier shard starts",
                    s.path.display()
                ),
            }
            for &(start, len) in &seg.episodes {
                store.episodes.push(Episode {
                    start: base + start,
                    len,
                    shard: k,
                });
            }
            if let Some(t) = seg.open_tail {
                open = Some((base + t, k));
            }
            store.shards.push(s.path);
            base += s.rows;
        }
        // The dataset's last episode may end without LAST (a cut file, or a collection stopped
        // early): keep it; its last rows simply cannot start an n-step sample past its end.
        if let Some((start, shard)) = open {
            store.episodes.push(Episode {
                start,
                len: base - start,
                shard,
            });
        }
        if store.frames.len() != base * store.frame_bytes() {
            bail!(
                "frame block holds {} bytes, expected {}",
                store.frames.len(),
                base * store.frame_bytes()
            );
        }
        let n = options.nstep;
        for (e, ep) in store.episodes.iter().enumerate() {
            // Rows 1..=len−n of the episode: each has an action and n following rewards inside it.
            for off in 1..(ep.len + 1).saturating_sub(n) {
                store.samples.push((ep.start + off, e));
            }
        }
        if store.samples.is_empty() {
            bail!(
                "{}: no episode is long enough for a {n}-step sample",
                store.shards[0].display()
            );
        }
        Ok(store)
    }

    fn report(&self, seconds: f64) -> LoadReport {
        LoadReport {
            shards: self.shards.len(),
            episodes: self.episodes.len(),
            rows: self.rows(),
            transitions: self.len(),
            frame_bytes: self.frames.len(),
            total_bytes: self.memory_bytes(),
            seconds,
        }
    }

    /// Number of valid samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
    pub fn rows(&self) -> usize {
        self.rewards.len()
    }
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }
    pub fn options(&self) -> StoreOptions {
        self.options
    }
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }
    /// (3, H, W) of one stored frame.
    pub fn frame_shape(&self) -> [usize; 3] {
        self.frame_shape
    }
    pub fn image_size(&self) -> usize {
        self.frame_shape[1]
    }
    /// Channels of a stacked observation.
    pub fn obs_channels(&self) -> usize {
        self.frame_shape[0] * self.options.frame_stack
    }
    pub fn frame_bytes(&self) -> usize {
        self.frame_shape.iter().product()
    }
    /// The contiguous frame block (rows × 3 × H × W), e.g. for a one-time device upload.
    pub fn frames(&self) -> &[u8] {
        &self.frames
    }
    pub fn frame(&self, row: usize) -> &[u8] {
        &self.frames[row * self.frame_bytes()..][..self.frame_bytes()]
    }
    pub fn action(&self, row: usize) -> &[f32] {
        &self.actions[row * self.action_dim..][..self.action_dim]
    }
    pub fn memory_bytes(&self) -> usize {
        self.frames.len()
            + 4 * (self.actions.len() + self.rewards.len() + self.discounts.len())
            + std::mem::size_of::<(usize, usize)>() * self.samples.len()
    }
    /// The store row of sample `k` (0 ≤ k < len).
    pub fn sample_row(&self, k: usize) -> usize {
        self.samples[k].0
    }

    /// Shard file and row inside it, for messages.
    pub fn locate(&self, row: usize) -> (&Path, usize) {
        let k = self.shard_starts.partition_point(|&s| s <= row) - 1;
        (&self.shards[k], row - self.shard_starts[k])
    }

    /// Rows whose frames form the stack ending just before `end` (exclusive), padded with the
    /// episode's first frame.
    fn stack_rows(&self, end: usize, ep: &Episode) -> Vec<usize> {
        let fs = self.options.frame_stack;
        (0..fs)
            .map(|k| (end + k).saturating_sub(fs).max(ep.start))
            .collect()
    }

    /// Write the stack of frames ending just before `end` (exclusive) in episode `episode`,
    /// unshifted, into `out` (3·frame_stack × H × W bytes). `end` may be one past the episode's
    /// last row: the stack of the final observation.
    pub fn write_stack_before(&self, end: usize, episode: usize, out: &mut [u8]) {
        let rows = self.stack_rows(end, &self.episodes[episode]);
        self.write_stack(&rows, Shift::identity(0), 0, out);
    }

    /// Frame rows of (obs, next obs) for sample `k`, oldest first.
    pub fn sample_frame_rows(&self, k: usize) -> (Vec<usize>, Vec<usize>) {
        let (row, e) = self.samples[k];
        let ep = &self.episodes[e];
        let obs = self.stack_rows(row, ep);
        let next = self.stack_rows(row + self.options.nstep, ep);
        (obs, next)
    }

    /// n-step reward and bootstrap discount of sample `k`.
    pub fn sample_return(&self, k: usize) -> (f32, f32) {
        let row = self.samples[k].0;
        let g = self.options.gamma;
        let (mut reward, mut discount) = (0.0f32, 1.0f32);
        for i in row..row + self.options.nstep {
            reward += discount * self.rewards[i];
            discount *= g * self.discounts[i];
        }
        (reward, discount)
    }

    /// Draw `batch` samples uniformly with replacement.
    pub fn sample_ids(&self, rng: &mut impl Rng, batch: usize) -> Vec<usize> {
        (0..batch)
            .map(|_| rng.random_range(0..self.samples.len()))
            .collect()
    }

    fn write_stack(&self, rows: &[usize], shift: Shift, pad: usize, out: &mut [u8]) {
        let fb = self.frame_bytes();
        for (r, dst) in rows.iter().zip(out.chunks_exact_mut(fb)) {
            random_shift_cpu(self.frame(*r), dst, self.image_size(), shift, pad);
        }
    }

    /// Build the batch of samples `ids` with the frames `frames` asks for, obs and next obs
    /// shifted by their own shifts (or not at all with `None`).
    pub fn batch(
        &self,
        ids: &[usize],
        shifts: Option<(&[Shift], &[Shift])>,
        pad: usize,
        frames: Frames,
    ) -> Batch {
        let b = ids.len();
        let obs_bytes = self.frame_bytes() * self.options.frame_stack;
        let (with_obs, with_next) = match frames {
            Frames::None => (false, false),
            Frames::Obs => (true, false),
            Frames::ObsAndNext => (true, true),
        };
        let mut batch = Batch {
            size: b,
            obs: if with_obs {
                vec![0; b * obs_bytes]
            } else {
                Vec::new()
            },
            next_obs: if with_next {
                vec![0; b * obs_bytes]
            } else {
                Vec::new()
            },
            action: Vec::with_capacity(b * self.action_dim),
            reward: Vec::with_capacity(b),
            discount: Vec::with_capacity(b),
            rows: Vec::with_capacity(b),
        };
        let none = Shift::identity(pad);
        let shift_of = |j: usize| shifts.map_or((none, none), |(a, b)| (a[j], b[j]));
        if with_obs {
            batch
                .obs
                .par_chunks_mut(obs_bytes)
                .enumerate()
                .for_each(|(j, out)| {
                    let (rows, _) = self.sample_frame_rows(ids[j]);
                    self.write_stack(&rows, shift_of(j).0, pad, out);
                });
        }
        if with_next {
            batch
                .next_obs
                .par_chunks_mut(obs_bytes)
                .enumerate()
                .for_each(|(j, out)| {
                    let (_, rows) = self.sample_frame_rows(ids[j]);
                    self.write_stack(&rows, shift_of(j).1, pad, out);
                });
        }
        for &k in ids {
            let row = self.samples[k].0;
            batch.action.extend_from_slice(self.action(row));
            let (r, d) = self.sample_return(k);
            batch.reward.push(r);
            batch.discount.push(d);
            batch.rows.push(row);
        }
        batch
    }

    /// Whether sample `k`'s observation `ahead` steps later is still in its episode.
    pub fn has_ahead(&self, k: usize, ahead: usize) -> bool {
        ahead <= self.steps_left(k)
    }

    /// Draw `batch` samples uniformly among those whose observation `ahead` steps later is in
    /// the same episode (rejection from the n-step samples; for `ahead` ≤ n every sample
    /// qualifies). `None` when no episode is long enough.
    pub fn sample_ids_ahead(
        &self,
        rng: &mut impl Rng,
        batch: usize,
        ahead: usize,
    ) -> Option<Vec<usize>> {
        if !self.episodes.iter().any(|e| e.len > ahead + 1) {
            return None;
        }
        Some(
            (0..batch)
                .map(|_| loop {
                    let k = rng.random_range(0..self.samples.len());
                    if self.has_ahead(k, ahead) {
                        break k;
                    }
                })
                .collect(),
        )
    }

    /// The observations of samples `ids` (in `batch.obs`) and their observations `ahead` steps
    /// later, in the same episode (in `batch.next_obs`), each with its own shift; actions are
    /// the samples' (the action taken at the first observation).
    pub fn batch_ahead(
        &self,
        ids: &[usize],
        ahead: usize,
        shifts: Option<(&[Shift], &[Shift])>,
        pad: usize,
    ) -> Batch {
        let mut batch = self.batch(ids, shifts, pad, Frames::Obs);
        batch.next_obs = self.obs_ahead(ids, &vec![ahead; ids.len()], shifts.map(|(_, b)| b), pad);
        batch
    }

    /// How many steps after sample `k`'s observation its episode still has an observation
    /// (the last one is the episode's final next observation).
    pub fn steps_left(&self, k: usize) -> usize {
        let (row, e) = self.samples[k];
        let ep = &self.episodes[e];
        ep.start + ep.len - row
    }

    /// The stacked observations `ahead[j]` steps after sample `ids[j]`'s, each in the sample's
    /// episode (`ahead[j]` ≤ `steps_left(ids[j])`), shifted by `shifts[j]` (or not at all).
    pub fn obs_ahead(
        &self,
        ids: &[usize],
        ahead: &[usize],
        shifts: Option<&[Shift]>,
        pad: usize,
    ) -> Vec<u8> {
        let obs_bytes = self.frame_bytes() * self.options.frame_stack;
        let none = Shift::identity(pad);
        let mut out = vec![0u8; ids.len() * obs_bytes];
        out.par_chunks_mut(obs_bytes)
            .enumerate()
            .for_each(|(j, out)| {
                let (row, e) = self.samples[ids[j]];
                assert!(
                    ahead[j] <= self.steps_left(ids[j]),
                    "an observation past its episode's end"
                );
                let rows = self.stack_rows(row + ahead[j], &self.episodes[e]);
                self.write_stack(&rows, shifts.map_or(none, |s| s[j]), pad, out);
            });
        out
    }

    /// Sample rows whose action vector has (near) zero norm: the BPR target `a/‖a‖` is
    /// undefined there.
    pub fn zero_norm_action_rows(&self) -> Vec<usize> {
        self.samples
            .iter()
            .map(|&(row, _)| row)
            .filter(|&row| self.action(row).iter().map(|a| a * a).sum::<f32>() < 1e-12)
            .collect()
    }
}
