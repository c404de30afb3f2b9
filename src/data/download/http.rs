//! One request to a host and what its answer means: the bearer token, `Range` from a byte on,
//! a refusal read as final or worth a retry (after the `Retry-After` the host gave), errors in
//! one line naming the URL.

use super::{proxy, Host, RemoteFile};

/// How long a host asked to be left alone (`Retry-After` on a 429 or 503), carried in a
/// retryable error so the next attempt waits at least that long.
#[derive(Debug)]
pub struct WaitFirst {
    pub seconds: u64,
    pub message: String,
}

impl std::fmt::Display for WaitFirst {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (it asks to wait {} s)", self.message, self.seconds)
    }
}

impl std::error::Error for WaitFirst {}

/// The longest `Retry-After` a download waits for.
const MAX_RETRY_AFTER: u64 = 600;

pub(crate) enum Failure {
    /// The host said no (a missing file), or the disk did, or a signal: retrying would not help.
    Final(anyhow::Error),
    /// A dropped connection, a timeout, a server error, a corrupt transfer: try again.
    Retry(anyhow::Error),
}

/// A response to `GET` from some byte on.
pub(super) enum Got {
    Body(Box<ureq::Response>),
    /// HTTP 416: nothing after the byte asked from; the host's `Content-Range: bytes */N`.
    NothingAfter(Option<u64>),
}

/// A host's "no such thing": a 404, or the hub's 401 to a caller without a token (which it
/// gives a repo that does not exist as well as a private one).
#[derive(Debug)]
pub struct NotFound(pub String);

impl std::fmt::Display for NotFound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NotFound {}

/// `GET url`, with the bearer token when given.
pub(crate) fn request(agent: &proxy::Http, url: &str, token: Option<&str>) -> ureq::Request {
    with_token(agent.get(url), token)
}

/// `request` with `Authorization: Bearer <token>` when there is one.
pub(super) fn with_token(request: ureq::Request, token: Option<&str>) -> ureq::Request {
    match token {
        Some(t) => request.set("Authorization", &format!("Bearer {t}")),
        None => request,
    }
}

/// What a failed request to `host` means, in one line naming `url`: [`NotFound`] and the other
/// refusals are final — but D4RL's 403, which its host answers while it is down; server errors,
/// rate limits and network failures (`unreachable_hint` added to theirs) are worth a retry, after
/// the `Retry-After` the host gave ([`WaitFirst`]).
pub(crate) fn failure(
    url: &str,
    e: ureq::Error,
    token_sent: bool,
    host: Host,
    unreachable_hint: &str,
) -> Failure {
    let name = host.name();
    match e {
        ureq::Error::Status(404, _) => Failure::Final(anyhow::Error::new(NotFound(format!(
            "{url}: {name} has no such file (HTTP 404)"
        )))),
        ureq::Error::Status(401, r)
            if host == Host::Hub
                && (!token_sent || r.header("X-Error-Code") == Some("RepoNotFound")) =>
        {
            Failure::Final(anyhow::Error::new(NotFound(format!(
                "{url}: HTTP 401 (no such repo, or a private or gated one: set $HF_TOKEN)"
            ))))
        }
        ureq::Error::Status(401, _) if host == Host::Hub => Failure::Final(anyhow::anyhow!(
            "{url}: the hub rejected $HF_TOKEN (HTTP 401: expired or revoked?); make a new \
             token, or unset $HF_TOKEN for public data"
        )),
        ureq::Error::Status(403, _) if host == Host::D4rl => Failure::Retry(anyhow::anyhow!(
            "{url}: {name} answered HTTP 403, as it does while it is down"
        )),
        ureq::Error::Status(code, _) if code < 500 && code != 429 => {
            let hint = if host == Host::Hub && code == 403 {
                " (a gated repo whose terms are not accepted, or a token without access)"
            } else {
                ""
            };
            Failure::Final(anyhow::anyhow!(
                "{url}: {name} refused the request (HTTP {code}){hint}"
            ))
        }
        ureq::Error::Status(code, r) => {
            let message = format!("{url}: {name} answered HTTP {code}");
            match r
                .header("Retry-After")
                .and_then(|v| v.trim().parse::<u64>().ok())
            {
                Some(secs) if code == 429 || code == 503 => {
                    Failure::Retry(anyhow::Error::new(WaitFirst {
                        seconds: secs.min(MAX_RETRY_AFTER),
                        message,
                    }))
                }
                _ => Failure::Retry(anyhow::anyhow!(message)),
            }
        }
        e => Failure::Retry(anyhow::anyhow!(
            "{url}: {name} cannot be reached ({}{unreachable_hint})",
            network_error(url, &e)
        )),
    }
}

/// `GET url` from byte `range_from` on (with the bearer token when given); a failure as
/// [`failure`] reads it.
pub(super) fn get(
    agent: &proxy::Http,
    url: &str,
    token: Option<&str>,
    host: Host,
    range_from: u64,
) -> std::result::Result<Got, Failure> {
    let mut request = request(agent, url, token);
    if range_from > 0 {
        request = request.set("Range", &format!("bytes={range_from}-"));
    }
    match request.call() {
        Ok(r) => Ok(Got::Body(Box::new(r))),
        Err(ureq::Error::Status(416, r)) if range_from > 0 => Ok(Got::NothingAfter(
            r.header("Content-Range").and_then(content_range_size),
        )),
        Err(e) => Err(failure(url, e, token.is_some(), host, "")),
    }
}

/// The `N` of a `Content-Range` header (`bytes 100-199/N`, `bytes */N`).
pub(super) fn content_range_size(header: &str) -> Option<u64> {
    header.rsplit_once('/')?.1.trim().parse().ok()
}

/// The first byte of a `Content-Range: bytes START-END/N` header.
pub(super) fn content_range_start(header: &str) -> Option<u64> {
    let range = header.trim().strip_prefix("bytes")?.trim();
    range.split_once('-')?.0.trim().parse().ok()
}

/// The size D4RL's host gives for `file` when asked with HEAD (None when it does not say).
pub(super) fn head_size(agent: &proxy::Http, file: &RemoteFile) -> Option<u64> {
    with_token(agent.head(&file.url), file.token.as_deref())
        .call()
        .ok()?
        .header("Content-Length")?
        .trim()
        .parse()
        .ok()
}

/// A network error in one line, without the URL ureq puts in front (the caller names it).
pub(super) fn network_error(url: &str, e: &ureq::Error) -> String {
    let text = e.to_string();
    let text = text
        .strip_prefix(url)
        .map(|t| t.trim_start_matches(':').trim_start())
        .unwrap_or(&text);
    one_line(text)
}

pub(super) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
