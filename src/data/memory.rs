//! How much memory a dataset may take: checked before loading, from the shard headers, so a
//! dataset larger than the machine stops at once with a message instead of an OOM kill after a
//! long load.

use anyhow::{bail, Result};

/// A byte count for people: kB, MB or GB (powers of 1000).
pub fn human_bytes(n: usize) -> String {
    let n = n as f64;
    if n >= 1e9 {
        format!("{:.2} GB", n / 1e9)
    } else if n >= 1e6 {
        format!("{:.1} MB", n / 1e6)
    } else {
        format!("{:.1} kB", n / 1e3)
    }
}

/// Bytes from a size like `8G`, `512M`, `64k` or `1234` (powers of 1024; `B` and `iB` optional).
pub fn parse_bytes(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let lower = t.to_ascii_lowercase();
    let body = lower.trim_end_matches("ib").trim_end_matches('b');
    let (digits, unit) = match body.char_indices().find(|(_, c)| c.is_ascii_alphabetic()) {
        Some((i, _)) => (&body[..i], &body[i..]),
        None => (body, ""),
    };
    let scale: u64 = match unit {
        "" => 1,
        "k" => 1 << 10,
        "m" => 1 << 20,
        "g" => 1 << 30,
        "t" => 1 << 40,
        _ => return Err(format!("'{s}': unknown unit (use k, M, G or T)")),
    };
    let value: f64 = digits
        .trim()
        .parse()
        .map_err(|_| format!("'{s}': not a size (e.g. 8G, 512M)"))?;
    if !(value.is_finite() && value >= 0.0) {
        return Err(format!("'{s}': not a size (e.g. 8G, 512M)"));
    }
    Ok((value * scale as f64) as u64)
}

/// The system's available memory (`MemAvailable` of /proc/meminfo), if it says.
pub fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = text
        .lines()
        .find(|l| l.starts_with("MemAvailable:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb * 1024)
}

/// The limit a load is checked against: `$VBPR_MAX_MEMORY` (what `--max-memory` sets) when
/// given, else the available memory; and where it came from, for the message.
pub fn limit() -> Result<Option<(u64, &'static str)>> {
    if let Ok(v) = std::env::var("VBPR_MAX_MEMORY") {
        if !v.is_empty() {
            let bytes = parse_bytes(&v).map_err(|e| anyhow::anyhow!("VBPR_MAX_MEMORY={e}"))?;
            return Ok(Some((bytes, "--max-memory / $VBPR_MAX_MEMORY")));
        }
    }
    Ok(available_bytes().map(|b| (b, "available memory (MemAvailable)")))
}

/// Stop before loading `what` if it needs more than the limit.
pub fn check(what: &str, needed: u64, detail: &str) -> Result<()> {
    if let Some((limit, source)) = limit()? {
        if needed > limit {
            bail!(
                "{what}: loading needs about {} ({detail}) but the limit is {} ({source}); use a \
                 machine with more memory, fewer shards (a dataset directory of a subset), or raise --max-memory",
                human_bytes(needed as usize),
                human_bytes(limit as usize)
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_bytes;

    #[test]
    fn sizes_parse_in_powers_of_1024() {
        assert_eq!(parse_bytes("1234"), Ok(1234));
        assert_eq!(parse_bytes("64k"), Ok(64 << 10));
        assert_eq!(parse_bytes("512M"), Ok(512 << 20));
        assert_eq!(parse_bytes("8G"), Ok(8 << 30));
        assert_eq!(parse_bytes("1.5GiB"), Ok(3 << 29));
        assert_eq!(parse_bytes("2gb"), Ok(2 << 30));
        assert!(parse_bytes("8X").is_err());
        assert!(parse_bytes("lots").is_err());
        assert!(parse_bytes("-1G").is_err());
    }
}
