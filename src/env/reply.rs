//! The env server's replies, read from bytes: what [`super::EnvServer`] reads from the server's
//! stdout, apart from the pipe so that any bytes (the fuzz tests') meet the same checks. Every
//! length a reply declares is checked before anything is allocated — a state against the
//! `state_dim` the env's INIT gave, a frame against its shape, a message's text and the INIT
//! reply against [`MAX_TEXT`] — so a corrupt reply is an error, never a huge allocation. What
//! the replies carry (observations, step results, the env's sizes) is defined here.

use std::io::Read;

/// An observation: the frame (3 × H × W, channel-first) when rendering, and the
/// proprioceptive state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Observation {
    pub frame: Option<Vec<u8>>,
    pub state: Vec<f32>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// Reward summed over the repeated physics steps.
    pub reward: f64,
    pub discount: f64,
    /// The episode ended (time limit in DMC).
    pub last: bool,
    pub obs: Observation,
}

/// The env's sizes, as its INIT reply gives them.
#[derive(Clone, Copy, Debug, serde::Deserialize)]
pub struct EnvInfo {
    pub action_dim: usize,
    pub state_dim: usize,
    pub frame_shape: Option<[usize; 3]>,
}

/// The longest message text or INIT reply a server sends (its JSON is a few hundred bytes).
pub const MAX_TEXT: usize = 1 << 20;
/// The most values an INIT may declare for a state or an action (MuJoCo's largest tasks have a
/// few hundred), and the most bytes for a frame.
const MAX_DIM: usize = 1 << 16;
const MAX_FRAME: usize = 1 << 26;

/// Why a reply could not be read: the pipe (the server died or hung: the caller says which) or
/// its bytes.
#[derive(Debug)]
pub enum ReplyError {
    Io(std::io::Error),
    Bad(String),
}

impl From<std::io::Error> for ReplyError {
    fn from(e: std::io::Error) -> Self {
        ReplyError::Io(e)
    }
}

type Reply<T> = std::result::Result<T, ReplyError>;

fn u32_le(r: &mut impl Read) -> Reply<usize> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b)?;
    Ok(u32::from_le_bytes(b) as usize)
}

/// `u32 len` then that many bytes, refused past `max`.
pub fn blob(r: &mut impl Read, max: usize, what: &str) -> Reply<Vec<u8>> {
    let n = u32_le(r)?;
    if n > max {
        return Err(ReplyError::Bad(format!(
            "{what} of {n} bytes declared (at most {max})"
        )));
    }
    let mut buf = vec![0u8; n];
    r.read_exact(&mut buf)?;
    Ok(buf)
}

/// A request's status byte: `Ok(None)` for 0 (done), else the server's error message.
pub fn status(r: &mut impl Read) -> Reply<Option<String>> {
    let mut s = [0u8; 1];
    r.read_exact(&mut s)?;
    Ok(match s[0] {
        0 => None,
        _ => Some(
            String::from_utf8_lossy(&blob(r, MAX_TEXT, "an error message")?)
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" "),
        ),
    })
}

/// INIT's reply: the env's sizes, as JSON, within bounds.
pub fn info(r: &mut impl Read) -> Reply<EnvInfo> {
    let text = blob(r, MAX_TEXT, "an INIT reply")?;
    let info: EnvInfo = serde_json::from_slice(&text)
        .map_err(|e| ReplyError::Bad(format!("bad INIT reply ({e})")))?;
    let frame = info
        .frame_shape
        .map_or(Some(0), |[c, h, w]| c.checked_mul(h)?.checked_mul(w));
    if info.action_dim == 0
        || info.action_dim > MAX_DIM
        || info.state_dim > MAX_DIM
        || frame.is_none_or(|f| f > MAX_FRAME)
    {
        return Err(ReplyError::Bad(format!(
            "bad INIT reply (action_dim {}, state_dim {}, frame_shape {:?}: outside what an env \
             can have)",
            info.action_dim, info.state_dim, info.frame_shape
        )));
    }
    Ok(info)
}

/// An observation: a frame flag (and the frame, of the INIT's shape), then the state, of the
/// INIT's `state_dim` floats.
pub fn observation(r: &mut impl Read, info: &EnvInfo) -> Reply<Observation> {
    let mut has = [0u8; 1];
    r.read_exact(&mut has)?;
    let frame = match (has[0], info.frame_shape) {
        (0, _) => None,
        (1, Some([c, h, w])) => {
            let mut f = vec![0u8; c * h * w];
            r.read_exact(&mut f)?;
            Some(f)
        }
        (1, None) => return Err(ReplyError::Bad("a frame from an env without one".into())),
        (b, _) => return Err(ReplyError::Bad(format!("frame flag {b} (0 or 1)"))),
    };
    let n = u32_le(r)?;
    if n != info.state_dim {
        return Err(ReplyError::Bad(format!(
            "a state of {n} values from an env of {}",
            info.state_dim
        )));
    }
    let mut raw = vec![0u8; 4 * n];
    r.read_exact(&mut raw)?;
    let state = raw
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(Observation { frame, state })
}

/// A step's reply after its status: reward and discount (f64), the last-step flag, the
/// observation.
pub fn step(r: &mut impl Read, info: &EnvInfo) -> Reply<StepResult> {
    let mut head = [0u8; 17];
    r.read_exact(&mut head)?;
    let f64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&head[i..i + 8]);
        f64::from_le_bytes(b)
    };
    let last = match head[16] {
        0 => false,
        1 => true,
        b => return Err(ReplyError::Bad(format!("last-step flag {b} (0 or 1)"))),
    };
    Ok(StepResult {
        reward: f64_at(0),
        discount: f64_at(8),
        last,
        obs: observation(r, info)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reply written as the server writes it reads back; a state of another length, a
    /// 4 GiB text and an unknown flag are errors, with nothing of their declared size made.
    #[test]
    fn replies_read_back_and_declared_sizes_are_checked_first() {
        let info = EnvInfo {
            action_dim: 2,
            state_dim: 3,
            frame_shape: Some([3, 2, 2]),
        };
        let mut bytes = Vec::new();
        bytes.extend(1.5f64.to_le_bytes());
        bytes.extend(0.99f64.to_le_bytes());
        bytes.push(1);
        bytes.push(1);
        bytes.extend([7u8; 12]);
        bytes.extend(3u32.to_le_bytes());
        for v in [1.0f32, -2.0, 0.5] {
            bytes.extend(v.to_le_bytes());
        }
        let got = step(&mut &bytes[..], &info).unwrap();
        assert_eq!((got.reward, got.discount, got.last), (1.5, 0.99, true));
        assert_eq!(got.obs.frame, Some(vec![7u8; 12]));
        assert_eq!(got.obs.state, vec![1.0, -2.0, 0.5]);
        let mut other = bytes.clone();
        other[17 + 1 + 12] = 4;
        let Err(ReplyError::Bad(why)) = step(&mut &other[..], &info) else {
            panic!("a state of 4 values read")
        };
        assert!(why.contains("4 values from an env of 3"), "{why}");
        let mut huge = vec![1u8];
        huge.extend(u32::MAX.to_le_bytes());
        let Err(ReplyError::Bad(why)) = status(&mut &huge[..]) else {
            panic!("a 4 GiB message read")
        };
        assert!(why.contains("4294967295 bytes declared"), "{why}");
        let mut flag = bytes.clone();
        flag[16] = 9;
        assert!(matches!(
            step(&mut &flag[..], &info),
            Err(ReplyError::Bad(_))
        ));
        // Cut short: the pipe's error, for the caller to name the server's fate.
        assert!(matches!(
            step(&mut &bytes[..20], &info),
            Err(ReplyError::Io(_))
        ));
    }
}
