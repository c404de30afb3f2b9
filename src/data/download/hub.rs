//! The Hugging Face hub, as `huggingface_hub` talks to it: a dataset repo's files listed by the
//! tree API (`GET {endpoint}/api/datasets/{repo}/tree/main/{path}[?recursive=true]`, pages
//! chained by a `Link: <…>; rel="next"` header; each file with its size, git blob id and, for an
//! LFS file, `lfs.oid` = its sha256), fetched from
//! `{endpoint}/datasets/{repo}/resolve/main/{path}` (which redirects LFS files to the CDN).
//! `$HF_ENDPOINT` moves the whole hub (a mirror, a test's server); `$HF_TOKEN` is sent when set.
//!
//! A listing is pinned to one commit: `main` is resolved first (`GET
//! /api/datasets/{repo}/revision/main`, its `sha`), and the tree and every file of the download
//! are read at that commit, so a push to the repo mid-download cannot mix two versions (a hub or
//! mirror without that endpoint is read at `main`).

use super::{Checksum, Failure, NotFound, RemoteFile};
use anyhow::{Context, Result};
use std::path::Path;
use std::time::Duration;

/// The hub's own address.
pub const HF_ENDPOINT: &str = "https://huggingface.co";

/// A hub: its address, the token to send, and a client.
pub struct Hub {
    pub endpoint: String,
    pub token: Option<String>,
    agent: super::proxy::Http,
    /// How often a failed listing is retried (`$VBPR_DOWNLOAD_RETRIES`).
    retries: u32,
}

/// A file in a dataset repo, as the tree API lists it.
#[derive(Clone, Debug, PartialEq)]
pub struct HubFile {
    /// Its path in the repo (`vd4rl/main/cheetah_run/expert/84px/0_cheetah_run_expert.hdf5`).
    pub path: String,
    pub size: u64,
    pub checksum: Checksum,
    /// The commit it was listed at (`main` where the hub would not say).
    pub revision: String,
}

#[derive(serde::Deserialize)]
struct TreeEntry {
    #[serde(rename = "type")]
    kind: String,
    path: String,
    #[serde(default)]
    size: u64,
    #[serde(default)]
    oid: String,
    #[serde(default)]
    lfs: Option<LfsInfo>,
}

#[derive(serde::Deserialize)]
struct LfsInfo {
    oid: String,
    size: u64,
}

impl Hub {
    /// `$HF_ENDPOINT` (else the hub's own address) and `$HF_TOKEN`, with the download timeout.
    pub fn from_env() -> Result<Hub> {
        let opts = super::FetchOptions::from_env(true, 1)?;
        let endpoint = std::env::var("HF_ENDPOINT")
            .ok()
            .filter(|v| !v.is_empty())
            .unwrap_or_else(|| HF_ENDPOINT.to_string());
        let token = std::env::var("HF_TOKEN").ok().filter(|v| !v.is_empty());
        Ok(Hub::new(&endpoint, token, opts.timeout, opts.retries))
    }

    pub fn new(endpoint: &str, token: Option<String>, timeout: Duration, retries: u32) -> Hub {
        Hub {
            endpoint: endpoint.trim_end_matches('/').to_string(),
            token,
            agent: super::proxy::Http::from_env(timeout),
            retries,
        }
    }

    /// The files under `path` in dataset repo `repo` (all levels below with `recursive`, else
    /// the folder's own files), every page of the listing. A missing repo or folder is a
    /// [`NotFound`] error.
    pub fn list_files(&self, repo: &str, path: &str, recursive: bool) -> Result<Vec<HubFile>> {
        let path = path.trim_matches('/');
        let revision = self.revision(repo)?;
        let url = format!(
            "{}/api/datasets/{repo}/tree/{revision}/{path}{}",
            self.endpoint,
            if recursive { "?recursive=true" } else { "" }
        );
        let entries: Vec<TreeEntry> = self.pages(&url, "a tree listing").map_err(|e| {
            if e.is::<NotFound>() {
                anyhow::Error::new(NotFound(format!(
                    "the hub has no folder '{path}' in dataset repo {repo} ({e})"
                )))
            } else {
                e
            }
        })?;
        Ok(entries
            .into_iter()
            .filter(|e| e.kind == "file")
            .map(|e| {
                let (size, checksum) = match e.lfs {
                    Some(lfs) => (lfs.size, Checksum::Sha256(lfs.oid)),
                    None => (e.size, Checksum::GitBlobSha1(e.oid)),
                };
                HubFile {
                    path: e.path,
                    size,
                    checksum,
                    revision: revision.clone(),
                }
            })
            .collect())
    }

    /// The commit `main` of dataset repo `repo` is at, or `main` itself when the hub has no
    /// revision endpoint (a 404: a mirror, an older hub).
    pub fn revision(&self, repo: &str) -> Result<String> {
        let url = format!("{}/api/datasets/{repo}/revision/main", self.endpoint);
        match self.get_json(&url) {
            Ok((v, _)) => Ok(v["sha"]
                .as_str()
                .filter(|s| !s.is_empty() && s.chars().all(|c| c.is_ascii_hexdigit()))
                .map_or_else(|| "main".to_string(), str::to_string)),
            Err(e) if e.is::<NotFound>() => Ok("main".to_string()),
            Err(e) => Err(e),
        }
    }

    /// The ids of the dataset repos of `author` (`farama-minari/mujoco`, …), every page.
    pub fn list_dataset_repos(&self, author: &str) -> Result<Vec<String>> {
        #[derive(serde::Deserialize)]
        struct Repo {
            id: String,
        }
        let url = format!("{}/api/datasets?author={author}", self.endpoint);
        let repos: Vec<Repo> = self.pages(&url, "a list of datasets")?;
        Ok(repos.into_iter().map(|r| r.id).collect())
    }

    /// The items of a JSON array listing at `url`, every page (`what` names it in errors).
    fn pages<T: serde::de::DeserializeOwned>(&self, url: &str, what: &str) -> Result<Vec<T>> {
        let (mut items, mut next) = (Vec::new(), Some(url.to_string()));
        while let Some(url) = next {
            let (body, link) = self.get_json(&url)?;
            let page: Vec<T> =
                serde_json::from_value(body).with_context(|| format!("{url}: not {what}"))?;
            items.extend(page);
            next = link;
        }
        Ok(items)
    }

    /// The JSON file at `path` in dataset repo `repo`, `None` when the repo has no such file.
    pub fn read_json(&self, repo: &str, path: &str) -> Result<Option<serde_json::Value>> {
        match self.get_json(&self.resolve_url(repo, "main", path)) {
            Ok((v, _)) => Ok(Some(v)),
            Err(e) if e.is::<NotFound>() => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Where the hub serves `path` of dataset repo `repo` at `revision`.
    pub fn resolve_url(&self, repo: &str, revision: &str, path: &str) -> String {
        format!(
            "{}/datasets/{repo}/resolve/{revision}/{path}",
            self.endpoint
        )
    }

    /// The download of hub file `file` of `repo` to `dest`.
    pub fn remote_file(&self, repo: &str, file: &HubFile, dest: &Path) -> RemoteFile {
        RemoteFile {
            url: self.resolve_url(repo, &file.revision, &file.path),
            dest: dest.to_path_buf(),
            size: Some(file.size),
            checksum: Some(file.checksum.clone()),
            token: self.token.clone(),
            host: super::Host::Hub,
        }
    }

    /// `GET url` as JSON, and the next page's URL from its `Link` header, retried with backoff
    /// (1 s, 2 s, …) as often as downloads are. A 404 is a [`NotFound`] error; anything else
    /// that fails is one line naming the URL.
    fn get_json(&self, url: &str) -> Result<(serde_json::Value, Option<String>)> {
        let mut attempt = 0;
        loop {
            match self.try_get_json(url) {
                Ok(v) => return Ok(v),
                Err(Failure::Final(e)) => return Err(e),
                Err(Failure::Retry(e)) if attempt >= self.retries => {
                    return Err(e.context(format!("{url}: gave up after {} attempts", attempt + 1)))
                }
                Err(Failure::Retry(_)) => {
                    std::thread::sleep(Duration::from_secs(1 << attempt.min(5)));
                    attempt += 1;
                }
            }
        }
    }

    fn try_get_json(
        &self,
        url: &str,
    ) -> std::result::Result<(serde_json::Value, Option<String>), Failure> {
        let response = super::request(&self.agent, url, self.token.as_deref())
            .call()
            .map_err(|e| {
                super::failure(
                    url,
                    e,
                    self.token.is_some(),
                    super::Host::Hub,
                    "; $HF_ENDPOINT moves it",
                )
            })?;
        let next = response.header("Link").and_then(next_link);
        let body = response.into_string().map_err(|e| {
            Failure::Retry(anyhow::anyhow!("{url}: the listing stopped mid-way ({e})"))
        })?;
        let value = serde_json::from_str(&body).map_err(|e| {
            Failure::Final(anyhow::anyhow!("{url}: the hub's answer is not JSON ({e})"))
        })?;
        Ok((value, next))
    }
}

/// The `rel="next"` URL of a `Link` header (`<https://…?cursor=…>; rel="next"`).
pub fn next_link(header: &str) -> Option<String> {
    header.split(',').find_map(|part| {
        let (url, params) = part.split_once(';')?;
        params
            .split(';')
            .any(|p| p.trim().replace(' ', "") == "rel=\"next\"")
            .then(|| {
                url.trim()
                    .trim_start_matches('<')
                    .trim_end_matches('>')
                    .to_string()
            })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_next_page_is_the_link_headers_rel_next() {
        assert_eq!(
            next_link(
                "<https://huggingface.co/api/datasets/conglu/vd4rl/tree/main/vd4rl?recursive=true&cursor=ZXlK>; rel=\"next\""
            )
            .as_deref(),
            Some("https://huggingface.co/api/datasets/conglu/vd4rl/tree/main/vd4rl?recursive=true&cursor=ZXlK")
        );
        assert_eq!(
            next_link("<http://a/1>; rel=\"prev\", <http://a/3>; rel=\"next\"").as_deref(),
            Some("http://a/3")
        );
        assert_eq!(next_link("<http://a/1>; rel=\"prev\""), None);
    }
}
