//! The HTTP client of every download, with the proxies the environment names, as curl, pip and
//! huggingface_hub read them: `HTTPS_PROXY` for https URLs and `HTTP_PROXY` for http ones
//! (either case), `ALL_PROXY` for both, and `NO_PROXY` (a comma list of hosts and domain
//! suffixes, `.example.org` or `example.org`, or `*`) for the hosts reached directly. ureq reads
//! none of them by itself here (and never `NO_PROXY`): on a site that only lets traffic out
//! through its proxy, every request would fail as "cannot be reached".

use std::time::Duration;

/// One client per route: direct, and through each scheme's proxy when one is set.
pub struct Http {
    direct: ureq::Agent,
    http: Option<ureq::Agent>,
    https: Option<ureq::Agent>,
    no_proxy: Vec<String>,
}

/// A variable of the environment, upper or lower case (the upper one first), when not empty.
fn var(name: &str) -> Option<(String, String)> {
    [name.to_string(), name.to_ascii_lowercase()]
        .into_iter()
        .find_map(|k| {
            std::env::var(&k)
                .ok()
                .filter(|v| !v.trim().is_empty())
                .map(|v| (k, v))
        })
}

fn builder(timeout: Duration) -> ureq::AgentBuilder {
    ureq::AgentBuilder::new()
        .timeout_connect(timeout)
        .timeout_read(timeout)
        // The hub redirects within itself (and to its CDN): keep the token on the same host.
        .redirect_auth_headers(ureq::RedirectAuthHeaders::SameHost)
        .user_agent(&format!("vbpr/{}", crate::version()))
}

/// A client through the proxy `$name` names (or `$ALL_PROXY`), if one is set and usable; an
/// unusable one is said once and left out.
fn proxied(timeout: Duration, name: &str) -> Option<ureq::Agent> {
    let (key, value) = var(name).or_else(|| var("ALL_PROXY"))?;
    match ureq::Proxy::new(value.trim()) {
        Ok(proxy) => Some(builder(timeout).proxy(proxy).build()),
        Err(e) => {
            eprintln!(
                "warning: ${key}={value}: not a proxy vbpr can use ({e}); connecting directly"
            );
            None
        }
    }
}

impl Http {
    /// From the environment's proxy variables; connects and reads give up after `timeout`.
    pub fn from_env(timeout: Duration) -> Http {
        let no_proxy = var("NO_PROXY")
            .map(|(_, v)| {
                v.split(',')
                    .map(|e| e.trim().to_ascii_lowercase())
                    .filter(|e| !e.is_empty())
                    .collect()
            })
            .unwrap_or_default();
        Http {
            direct: builder(timeout).build(),
            http: proxied(timeout, "HTTP_PROXY"),
            https: proxied(timeout, "HTTPS_PROXY"),
            no_proxy,
        }
    }

    /// `GET url` through the route its scheme and host take.
    pub fn get(&self, url: &str) -> ureq::Request {
        self.route(url).get(url)
    }

    /// `HEAD url`, the same way.
    pub fn head(&self, url: &str) -> ureq::Request {
        self.route(url).head(url)
    }

    /// The agent a request to `url` goes through: its scheme's proxy unless `NO_PROXY` names
    /// the host.
    fn route(&self, url: &str) -> &ureq::Agent {
        let (scheme, rest) = url.split_once("://").unwrap_or(("", url));
        let authority = rest.split(['/', '?', '#']).next().unwrap_or("");
        let host = authority.rsplit_once('@').map_or(authority, |(_, h)| h);
        let host = match host.strip_prefix('[') {
            Some(v6) => v6.split(']').next().unwrap_or(v6),
            None => host.split(':').next().unwrap_or(host),
        };
        let proxy = match scheme.to_ascii_lowercase().as_str() {
            "https" => self.https.as_ref(),
            "http" => self.http.as_ref(),
            _ => None,
        };
        match proxy {
            Some(agent) if !bypasses(host, &self.no_proxy) => agent,
            _ => &self.direct,
        }
    }
}

/// Whether `NO_PROXY`'s entries send `host` direct: `*`, the host itself, or a domain it is in
/// (`example.org` and `.example.org` both match `hub.example.org`); a `:port` on an entry is
/// not compared.
pub fn bypasses(host: &str, no_proxy: &[String]) -> bool {
    let host = host.to_ascii_lowercase();
    no_proxy.iter().any(|entry| {
        let entry = match entry.strip_prefix('[') {
            Some(v6) => v6.split(']').next().unwrap_or(v6),
            None => entry
                .rsplit_once(':')
                .filter(|(_, p)| p.parse::<u16>().is_ok())
                .map_or(entry.as_str(), |(h, _)| h),
        };
        let domain = entry.trim_start_matches('.');
        entry == "*" || host == domain || host.ends_with(&format!(".{domain}"))
    })
}

#[cfg(test)]
mod tests {
    use super::bypasses;

    #[test]
    fn no_proxy_matches_hosts_domains_and_star() {
        let list =
            |s: &str| -> Vec<String> { s.split(',').map(|e| e.trim().to_string()).collect() };
        let no = list("localhost, .internal.org, example.com:8080, 10.0.0.1");
        assert!(bypasses("localhost", &no));
        assert!(bypasses("hub.internal.org", &no));
        assert!(bypasses("internal.org", &no));
        assert!(bypasses("cdn.example.com", &no));
        assert!(bypasses("10.0.0.1", &no));
        assert!(!bypasses("huggingface.co", &no));
        assert!(!bypasses("notexample.com", &no));
        assert!(bypasses("anything", &list("*")));
        assert!(!bypasses("anything", &[]));
    }
}
