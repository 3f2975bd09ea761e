//! `qrl upgrade`: converts run directories of the earlier layout, whose checkpoint
//! (`checkpoint.bin`) and policy (`policy.ckpt`) were length-prefixed binary files and whose
//! configuration kept the loop settings under `[agent]`, into the current layout
//! (`checkpoint.safetensors`, `policy.safetensors`, the settings under `[train]`).
//!
//! The reader below exists only for this conversion; nothing else reads the old files. A
//! converted run resumes and evaluates exactly as the old one would have: the tensors are
//! copied bit for bit, and the replay buffer, counters and random-number state carried over.

use std::path::{Path, PathBuf};

use rl_core::{TensorData, Tensors};

use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};

const OLD_CHECKPOINT: &str = "checkpoint.bin";
const OLD_POLICY: &str = "policy.ckpt";
const LOOP_KEYS: [&str; 3] = ["start_steps", "update_after", "update_every"];

/// What [`upgrade`] converted.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Upgraded {
    /// The files written, in the current layout.
    pub written: Vec<PathBuf>,
    /// The old files, renamed with a `.old` suffix (kept, not deleted).
    pub kept: Vec<PathBuf>,
}

/// Converts the run directory `dir` in place. Old files are kept beside the new ones with a
/// `.old` suffix, so nothing is lost; a directory already in the current layout is left as
/// it is.
///
/// # Errors
/// [`ExperimentError::Malformed`] naming the file when an old file cannot be read; IO errors.
pub fn upgrade(dir: &Path) -> Result<Upgraded> {
    let paths = RunPaths::new(dir);
    let mut out = Upgraded::default();
    let config = paths.config();
    // Not a run directory of either layout: say so instead of "already current".
    let known = [
        config.clone(),
        paths.checkpoint(),
        paths.policy(),
        dir.join(OLD_CHECKPOINT),
        dir.join(OLD_POLICY),
    ];
    if !dir.is_dir() || !known.iter().any(|p| p.exists()) {
        return Err(ExperimentError::invalid(
            "DIR",
            format!(
                "{} is not a run directory (none of config.toml, a checkpoint or a policy \
                 file in it)",
                dir.display()
            ),
        ));
    }
    if config.exists() {
        let text = fsio::read_to_string(&config)?;
        if let Some(new) = upgrade_config(&text, &config)? {
            fsio::write_atomic(&dir.join("config.toml.old"), text.as_bytes())?;
            fsio::write_atomic(&config, new.as_bytes())?;
            out.written.push(config);
        }
    }
    for (old, new, convert) in [
        (
            OLD_POLICY,
            paths.policy(),
            convert_policy as fn(&[u8], &Path) -> Result<Tensors>,
        ),
        (OLD_CHECKPOINT, paths.checkpoint(), convert_checkpoint),
    ] {
        let old_path = dir.join(old);
        if !old_path.exists() {
            continue;
        }
        let tensors = convert(&fsio::read(&old_path)?, &old_path)?;
        fsio::write_atomic(&new, &tensors.to_bytes()?)?;
        let kept = dir.join(format!("{old}.old"));
        std::fs::rename(&old_path, &kept)
            .map_err(|e| ExperimentError::io("renaming", &old_path, e))?;
        out.written.push(new);
        out.kept.push(kept);
    }
    Ok(out)
}

/// The configuration with the loop settings moved from `[agent]` to `[train]`; `None` when
/// there is nothing to move.
fn upgrade_config(text: &str, path: &Path) -> Result<Option<String>> {
    let mut table: toml::Table = toml::from_str(text).map_err(|e| malformed(path, e))?;
    let mut moved = Vec::new();
    if let Some(toml::Value::Table(agent)) = table.get_mut("agent") {
        for key in LOOP_KEYS {
            if let Some(v) = agent.remove(key) {
                moved.push((key, v));
            }
        }
    }
    if moved.is_empty() {
        return Ok(None);
    }
    let train = table
        .entry("train")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(train) = train else {
        return Err(malformed(path, "`train` is not a table"));
    };
    for (key, v) in moved {
        train.insert(key.to_owned(), v);
    }
    toml::to_string_pretty(&table)
        .map(Some)
        .map_err(|e| malformed(path, e))
}

fn malformed(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Malformed {
        path: path.to_owned(),
        message: format!("{e}"),
    }
}

/// Reads little-endian fields of the old files, failing on truncation.
struct Reader<'a> {
    data: &'a [u8],
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.data.len() < n {
            return Err(malformed(self.path, "truncated"));
        }
        let (head, tail) = self.data.split_at(n);
        self.data = tail;
        Ok(head)
    }
    fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
    }
    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes(b.try_into().unwrap_or([0; 4])))
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn len(&mut self) -> Result<usize> {
        let n = self.u64()?;
        usize::try_from(n)
            .ok()
            .filter(|&n| n <= self.data.len())
            .ok_or_else(|| malformed(self.path, "truncated"))
    }
    fn part(&mut self) -> Result<&'a [u8]> {
        let n = self.len()?;
        self.take(n)
    }
    fn f32s(&mut self, n: usize, out: &mut Vec<f32>) -> Result<()> {
        let bytes = self.take(
            n.checked_mul(4)
                .ok_or_else(|| malformed(self.path, "too large"))?,
        )?;
        out.extend(
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
        );
        Ok(())
    }
    fn magic(&mut self, magic: &[u8; 8]) -> Result<()> {
        if self.take(8)? != magic {
            return Err(malformed(
                self.path,
                "not a file of the earlier layout (bad magic)",
            ));
        }
        Ok(())
    }
}

/// The weights of an old file's safetensors blob, as tensors.
fn weights(blob: &[u8], path: &Path) -> Result<Tensors> {
    let st = safetensors::SafeTensors::deserialize(blob).map_err(|e| malformed(path, e))?;
    let mut t = Tensors::new();
    for (name, view) in st.iter() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(malformed(path, format!("`{name}` is not F32")));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        t.insert_f32(name, view.shape(), data)?;
    }
    Ok(t)
}

/// The old JSON metadata with the loop settings dropped from its `params` (they moved out
/// of the agent's parameters) and, for checkpoints from before learning-rate schedules,
/// the configured rates filled in.
fn meta_json(bytes: &[u8], path: &Path, checkpoint: bool) -> Result<serde_json::Value> {
    let mut meta: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| malformed(path, e))?;
    let params = meta
        .get_mut("params")
        .and_then(serde_json::Value::as_object_mut)
        .ok_or_else(|| malformed(path, "metadata without `params`"))?;
    for key in LOOP_KEYS {
        params.remove(key);
    }
    if checkpoint
        && meta
            .get("learning_rates")
            .is_none_or(serde_json::Value::is_null)
    {
        let p = &meta["params"];
        meta["learning_rates"] =
            serde_json::json!({"actor": p["actor_lr"], "critic": p["critic_lr"]});
    }
    Ok(meta)
}

fn convert_policy(bytes: &[u8], path: &Path) -> Result<Tensors> {
    let mut r = Reader { data: bytes, path };
    r.magic(b"TD3POLI1")?;
    let meta = meta_json(r.part()?, path, false)?;
    let mut t = weights(r.part()?, path)?;
    t.set_json(td3::POLICY_KEY, &meta)?;
    // Check it the way a reader will.
    td3::Policy::from_tensors(&t).map_err(|e| malformed(path, e))?;
    Ok(t)
}

/// The old replay buffer (`TD3RBUF1`) as the tensors `td3::ReplayBuffer::to_tensors` writes.
fn buffer(bytes: &[u8], path: &Path) -> Result<Tensors> {
    let mut r = Reader { data: bytes, path };
    r.magic(b"TD3RBUF1")?;
    let obs_dim = r.u64()? as usize;
    let act_dim = r.u64()? as usize;
    let capacity = r.u64()?;
    let head = r.u64()?;
    let len = r.u64()? as usize;
    if obs_dim == 0 || act_dim == 0 || len as u64 > capacity {
        return Err(malformed(path, "inconsistent replay buffer header"));
    }
    let (mut obs, mut act, mut rew) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..len {
        r.f32s(obs_dim, &mut obs)?;
        r.f32s(act_dim, &mut act)?;
        r.f32s(1, &mut rew)?;
    }
    let n_ep = r.u64()? as usize;
    let (mut start, mut elen, mut flags, mut finals) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..n_ep {
        start.push(r.u64()?);
        elen.push(u64::from(r.u32()?));
        flags.push(r.u8()?);
        r.f32s(obs_dim, &mut finals)?;
    }
    let mut t = Tensors::new();
    t.insert_f32("obs", &[len, obs_dim], obs)?;
    t.insert_f32("action", &[len, act_dim], act)?;
    t.insert_f32("reward", &[len], rew)?;
    t.insert("episode_start", &[n_ep], TensorData::U64(start))?;
    t.insert("episode_len", &[n_ep], TensorData::U64(elen))?;
    t.insert("episode_flags", &[n_ep], TensorData::U8(flags))?;
    t.insert_f32("final_obs", &[n_ep, obs_dim], finals)?;
    t.set_json(
        "buffer",
        &serde_json::json!({"obs_dim": obs_dim, "act_dim": act_dim, "capacity": capacity, "head": head, "len": len}),
    )?;
    Ok(t)
}

fn convert_checkpoint(bytes: &[u8], path: &Path) -> Result<Tensors> {
    let mut r = Reader { data: bytes, path };
    r.magic(b"QRLCKPT1")?;
    let agent_bytes = r.part()?;
    let buffer_bytes = r.part()?;
    let runner: serde_json::Value =
        serde_json::from_slice(r.part()?).map_err(|e| malformed(path, e))?;
    let mut a = Reader {
        data: agent_bytes,
        path,
    };
    a.magic(b"TD3CKPT1")?;
    let meta = meta_json(a.part()?, path, true)?;
    let mut agent = weights(a.part()?, path)?;
    agent.set_json(td3::CHECKPOINT_KEY, &meta)?;
    agent.nest("buffer.", buffer(buffer_bytes, path)?);
    // Check it the way a resume will.
    td3::Agent::from_tensors(&agent).map_err(|e| malformed(path, e))?;
    let mut ck = Tensors::new();
    ck.nest(rl_core::AGENT_PREFIX, agent);
    let state = runner
        .get("state")
        .ok_or_else(|| malformed(path, "no trainer state"))?;
    let state: rl_core::TrainState =
        serde_json::from_value(state.clone()).map_err(|e| malformed(path, e))?;
    ck.set_json(rl_core::STATE_KEY, &state)?;
    let log_bytes = runner
        .get("log_bytes")
        .and_then(serde_json::Value::as_u64)
        .ok_or_else(|| malformed(path, "no log length"))?;
    crate::run::mark_checkpoint(&mut ck, log_bytes);
    Ok(ck)
}
