//! `vbpr download` against local mocks of each host (a plain HTTP server on 127.0.0.1 started
//! here, with Range support): D4RL's file host, and the Hugging Face hub's tree API (paged by
//! `Link` headers, LFS sha256 and git blob ids) and `resolve/main` file URLs as V-D4RL's mirror
//! `conglu/vd4rl` and Minari's remote `farama-minari` lay them out. Checked: whole downloads
//! byte for byte that `vbpr inspect` then reads, a transfer cut off and resumed with a Range, a
//! corrupt file caught by its checksum, a 404 name, a stalled server hitting the timeout,
//! mistyped names answered with the closest, listings, and second downloads that fetch nothing.

mod common;

use common::*;
use sha1::Digest as _;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::{Arc, Mutex};

/// What the mock host does with a request for a route.
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Serve,
    /// The first response sends half the bytes and closes the connection.
    CutOnce,
    /// Headers, then nothing.
    Stall,
    /// Ignores Range: always the whole file with 200.
    NoRange,
    /// The first ranged request is answered 206 with the whole file (a wrong Content-Range).
    WrongRangeOnce,
    /// The body in 4 KB pieces 30 ms apart (a slow link: time to send a signal mid-transfer).
    Trickle,
    /// Every response sends at most 8 KB of what is asked, then closes (a flaky link that
    /// makes progress on each attempt).
    CutEvery,
    /// The first request is answered `503` with `Retry-After: 2`, the rest served.
    BusyOnce,
    /// The first request is answered `403` (D4RL's host while it is down), the rest served.
    ForbiddenOnce,
}

#[derive(Clone)]
struct Route {
    target: String,
    body: Vec<u8>,
    mode: Mode,
    /// A `Link` header (the hub's next page).
    link: Option<String>,
    /// Answer `302 Found` with this `Location` (the hub sending a file to its CDN).
    redirect: Option<String>,
}

fn route(target: &str, body: Vec<u8>) -> Route {
    Route {
        target: target.to_string(),
        body,
        mode: Mode::Serve,
        link: None,
        redirect: None,
    }
}

/// A host on 127.0.0.1 serving `routes(base)` by exact request target (path and query; Range
/// `bytes=N-` answered with 206), anything else 404. Returns its base URL and the log of the
/// request targets it saw (with `range` when one was asked).
fn mock_host(routes: impl FnOnce(&str) -> Vec<Route>) -> (String, Arc<Mutex<Vec<String>>>) {
    let (base, seen, _) = mock_host_at("127.0.0.1", routes);
    (base, seen)
}

/// `mock_host` under the name `host` (which must resolve to 127.0.0.1), also returning what
/// each request sent as `Authorization` (`<target> <header or "none">`, in arrival order).
type Log = Arc<Mutex<Vec<String>>>;
fn mock_host_at(host: &str, routes: impl FnOnce(&str) -> Vec<Route>) -> (String, Log, Log) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let base = format!("http://{host}:{}", listener.local_addr().unwrap().port());
    let routes = routes(&base);
    let (seen, auth) = (Log::default(), Log::default());
    let (log, auth_log) = (seen.clone(), auth.clone());
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let routes = routes.clone();
            let (log, auth_log) = (log.clone(), auth_log.clone());
            std::thread::spawn(move || serve(stream, &routes, &log, &auth_log));
        }
    });
    (base, seen, auth)
}

fn serve(
    mut stream: TcpStream,
    routes: &[Route],
    log: &Mutex<Vec<String>>,
    auth_log: &Mutex<Vec<String>>,
) {
    let mut reader = BufReader::new(stream.try_clone().unwrap());
    let mut request = String::new();
    reader.read_line(&mut request).unwrap();
    let target = request.split_whitespace().nth(1).unwrap_or("").to_string();
    let mut from = 0usize;
    let mut auth = "none".to_string();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
            break;
        }
        if let Some(r) = line.to_ascii_lowercase().strip_prefix("range: bytes=") {
            from = r.trim().trim_end_matches('-').parse().unwrap();
        }
        if line.to_ascii_lowercase().starts_with("authorization:") {
            auth = line["authorization:".len()..].trim().to_string();
        }
    }
    // HEAD (how D4RL's files are sized): the length, no body, not logged with the transfers.
    if request.starts_with("HEAD ") {
        let head = match routes.iter().find(|r| r.target == target) {
            Some(r) => format!(
                "HTTP/1.1 200 OK\r\nContent-Length: {}\r\nAccept-Ranges: bytes\r\nConnection: close\r\n\r\n",
                r.body.len()
            ),
            None => "HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n".to_string(),
        };
        let _ = stream.write_all(head.as_bytes());
        return;
    }
    let n = {
        let mut log = log.lock().unwrap();
        let n = log.iter().filter(|t| t.starts_with(&target)).count();
        log.push(if from > 0 {
            format!("{target} range")
        } else {
            target.clone()
        });
        auth_log.lock().unwrap().push(format!("{target} {auth}"));
        n
    };
    let Some(r) = routes.iter().find(|r| r.target == target) else {
        let _ = stream.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n");
        return;
    };
    if let Some(to) = &r.redirect {
        let head = format!(
            "HTTP/1.1 302 Found\r\nLocation: {to}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        );
        let _ = stream.write_all(head.as_bytes());
        return;
    }
    if n == 0 && r.mode == Mode::BusyOnce {
        let _ = stream.write_all(
            b"HTTP/1.1 503 Service Unavailable\r\nRetry-After: 2\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
        );
        return;
    }
    if n == 0 && r.mode == Mode::ForbiddenOnce {
        let _ = stream
            .write_all(b"HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
        return;
    }
    let len = r.body.len();
    if from >= len && from > 0 && r.mode != Mode::NoRange {
        let head = format!(
            "HTTP/1.1 416 Range Not Satisfiable\r\nContent-Range: bytes */{len}\r\nContent-Length: 0\r\n\r\n"
        );
        let _ = stream.write_all(head.as_bytes());
        return;
    }
    let wrong = r.mode == Mode::WrongRangeOnce && from > 0 && n == 0;
    let from = if r.mode == Mode::NoRange || wrong {
        0
    } else {
        from
    };
    let rest = &r.body[from..];
    let (status, range) = if from > 0 || wrong {
        (
            "206 Partial Content",
            format!("Content-Range: bytes {from}-{}/{len}\r\n", len - 1),
        )
    } else {
        ("200 OK", String::new())
    };
    let link = r
        .link
        .as_ref()
        .map(|l| format!("Link: <{l}>; rel=\"next\"\r\n"))
        .unwrap_or_default();
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Length: {}\r\nAccept-Ranges: bytes\r\n{range}{link}Connection: close\r\n\r\n",
        rest.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    match r.mode {
        Mode::Stall => std::thread::sleep(std::time::Duration::from_secs(30)),
        Mode::CutOnce if n == 0 => {
            let _ = stream.write_all(&rest[..rest.len() / 2]);
        }
        Mode::CutEvery => {
            let _ = stream.write_all(&rest[..rest.len().min(8192)]);
        }
        Mode::Trickle => {
            for piece in rest.chunks(4096) {
                if stream.write_all(piece).is_err() {
                    return;
                }
                std::thread::sleep(std::time::Duration::from_millis(30));
            }
        }
        _ => {
            let _ = stream.write_all(rest);
        }
    }
}

fn download(env: (&str, &str), args: &[&str], dir: &Path) -> std::process::Output {
    vbpr()
        .arg("download")
        .args(args)
        .args(["--quiet", "--data-dir"])
        .arg(dir)
        .env(env.0, env.1)
        .env("VBPR_DOWNLOAD_TIMEOUT", "2")
        .env("VBPR_DOWNLOAD_RETRIES", "1")
        .output()
        .unwrap()
}

fn ok(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn failed(out: &std::process::Output) -> String {
    assert!(!out.status.success(), "succeeded");
    String::from_utf8_lossy(&out.stderr).to_string()
}

/// A forward HTTP proxy on 127.0.0.1 that alone knows the host `name` (a name no resolver
/// has: `*.invalid`) and sends its requests to `to`, logging each request line it forwards.
fn mock_proxy(name: &str, to: std::net::SocketAddr) -> (String, Arc<Mutex<Vec<String>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let log = seen.clone();
    let name = name.to_string();
    std::thread::spawn(move || {
        for client in listener.incoming().flatten() {
            let (log, name) = (log.clone(), name.clone());
            std::thread::spawn(move || forward(client, &name, to, &log));
        }
    });
    (url, seen)
}

/// One proxied request: `GET http://name:port/path` becomes `GET /path` to `to`; the answer
/// (the mock hosts close after one) is copied back.
fn forward(mut client: TcpStream, name: &str, to: std::net::SocketAddr, log: &Mutex<Vec<String>>) {
    let mut reader = BufReader::new(client.try_clone().unwrap());
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    let mut words = line.split_whitespace();
    let (method, target, version) = (
        words.next().unwrap_or(""),
        words.next().unwrap_or(""),
        words.next().unwrap_or(""),
    );
    let rest = target.strip_prefix("http://").unwrap_or("");
    let authority = rest.split('/').next().unwrap_or("");
    if authority.split(':').next() != Some(name) {
        let _ = client.write_all(b"HTTP/1.1 502 Bad Gateway\r\nContent-Length: 0\r\n\r\n");
        return;
    }
    log.lock().unwrap().push(line.trim().to_string());
    let mut upstream = TcpStream::connect(to).unwrap();
    let path = &rest[authority.len()..];
    upstream
        .write_all(format!("{method} {path} {version}\r\n").as_bytes())
        .unwrap();
    loop {
        let mut header = String::new();
        if reader.read_line(&mut header).unwrap_or(0) == 0 {
            break;
        }
        upstream.write_all(header.as_bytes()).unwrap();
        if header == "\r\n" {
            break;
        }
    }
    let _ = std::io::copy(&mut upstream, &mut client);
}

/// Behind a site's proxy: a host only the proxy can reach (`d4rl.invalid`) is downloaded byte
/// for byte through `HTTP_PROXY`; `NO_PROXY` naming it sends vbpr direct, where the name
/// resolves nowhere (one line, the proxy asked nothing); without the variable vbpr cannot
/// reach it either.
#[test]
fn a_download_goes_through_the_environments_proxy_unless_no_proxy_names_the_host() {
    let dir = temp_dir("download-proxy");
    let name = "hopper-expert-v2";
    let file = "hopper_expert-v2.hdf5";
    write_state_dataset(&dir.join("source").join(file), 120);
    let body = std::fs::read(dir.join("source").join(file)).unwrap();
    let target = format!("/{file}");
    let (base, seen_host) = mock_host(|_| vec![route(&target, body.clone())]);
    let addr: std::net::SocketAddr = base.trim_start_matches("http://").parse().unwrap();
    let (proxy, seen_proxy) = mock_proxy("d4rl.invalid", addr);
    let hidden = format!("http://d4rl.invalid:{}", addr.port());
    let get = |out: &str, extra: &[(&str, &str)]| {
        let mut c = vbpr();
        c.args(["download", "--dataset", name, "--quiet", "--data-dir"])
            .arg(dir.join(out))
            .env("VBPR_D4RL_URL", &hidden)
            .env("VBPR_DOWNLOAD_TIMEOUT", "2")
            .env("VBPR_DOWNLOAD_RETRIES", "0");
        for (k, v) in extra {
            c.env(k, v);
        }
        c.output().unwrap()
    };
    ok(&get("through", &[("HTTP_PROXY", &proxy)]));
    assert_eq!(std::fs::read(dir.join("through").join(file)).unwrap(), body);
    // Both requests through the proxy: D4RL's size (HEAD), then the file.
    assert_eq!(
        *seen_proxy.lock().unwrap(),
        vec![
            format!("HEAD {hidden}{target} HTTP/1.1"),
            format!("GET {hidden}{target} HTTP/1.1")
        ]
    );
    assert_eq!(*seen_host.lock().unwrap(), vec![target.clone()]);
    // The lower-case spelling too, and NO_PROXY naming the host's domain: direct, unreachable.
    let err = failed(&get(
        "bypassed",
        &[("http_proxy", &proxy), ("NO_PROXY", "localhost,.invalid")],
    ));
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert_eq!(
        seen_proxy.lock().unwrap().len(),
        2,
        "NO_PROXY went through the proxy"
    );
    failed(&get("direct", &[]));
    assert!(!dir.join("direct").join(file).exists());
}

/// Real networks: a link that cuts every transfer after 8 KB still finishes byte for byte with
/// one retry allowed (each attempt that moves the file on starts the count again); a 503 with
/// `Retry-After: 2` is waited out that long, not the 1 s backoff; D4RL's 403 (its host while it
/// is down) is retried and its words name no token; a token the hub rejects is said so, in one
/// line, not "set $HF_TOKEN".
#[test]
fn downloads_ride_out_flaky_links_busy_hosts_and_say_when_a_token_is_stale() {
    let dir = temp_dir("download-networks");
    let name = "walker2d-expert-v2";
    let file = "walker2d_expert-v2.hdf5";
    write_state_dataset(&dir.join("source").join(file), 150);
    let body = std::fs::read(dir.join("source").join(file)).unwrap();
    assert!(
        body.len() > 3 * 8192,
        "{} bytes: not enough cuts",
        body.len()
    );
    let target = format!("/{file}");
    let host = |mode: Mode| {
        let mut r = route(&target, body.clone());
        r.mode = mode;
        mock_host(move |_| vec![r])
    };
    let d4rl = |base: &str, out: &str| {
        download(
            ("VBPR_D4RL_URL", base),
            &["--dataset", name],
            &dir.join(out),
        )
    };
    let (flaky, seen) = host(Mode::CutEvery);
    ok(&d4rl(&flaky, "flaky"));
    assert_eq!(std::fs::read(dir.join("flaky").join(file)).unwrap(), body);
    let attempts = seen.lock().unwrap().len();
    assert!(attempts > 3, "{attempts} attempts for {} bytes", body.len());

    let (busy, seen) = host(Mode::BusyOnce);
    let t0 = std::time::Instant::now();
    ok(&d4rl(&busy, "busy"));
    assert!(
        t0.elapsed() >= std::time::Duration::from_secs(2),
        "{:?}",
        t0.elapsed()
    );
    assert_eq!(seen.lock().unwrap().len(), 2);
    assert_eq!(std::fs::read(dir.join("busy").join(file)).unwrap(), body);

    let (forbidden, seen) = host(Mode::ForbiddenOnce);
    ok(&d4rl(&forbidden, "forbidden"));
    assert_eq!(seen.lock().unwrap().len(), 2, "D4RL's 403 was not retried");
    let down = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = down.local_addr().unwrap();
    std::thread::spawn(move || {
        for mut s in down.incoming().flatten() {
            let mut line = String::new();
            let _ = BufReader::new(s.try_clone().unwrap()).read_line(&mut line);
            let _ = s.write_all(
                b"HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
            );
        }
    });
    let err = failed(&d4rl(&format!("http://{addr}"), "down"));
    assert!(err.contains("D4RL's host answered HTTP 403"), "{err}");
    assert!(!err.contains("HF_TOKEN"), "{err}");

    // A hub that rejects every token.
    let hub = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let hub_url = format!("http://{}", hub.local_addr().unwrap());
    std::thread::spawn(move || {
        for mut s in hub.incoming().flatten() {
            let mut reader = BufReader::new(s.try_clone().unwrap());
            let mut line = String::new();
            while reader.read_line(&mut line).unwrap_or(0) > 2 {
                line.clear();
            }
            let _ = s.write_all(
                b"HTTP/1.1 401 Unauthorized\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
            );
        }
    });
    let out = vbpr()
        .args([
            "download",
            "--dataset",
            "cheetah_run_medium_expert",
            "--quiet",
            "--data-dir",
        ])
        .arg(dir.join("stale"))
        .env("HF_ENDPOINT", &hub_url)
        .env("HF_TOKEN", "hf_expired")
        .env("VBPR_DOWNLOAD_RETRIES", "0")
        .output()
        .unwrap();
    let err = failed(&out);
    assert!(
        err.contains("rejected $HF_TOKEN") && err.contains("unset $HF_TOKEN"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn d4rl_download_from_a_mock_host_resumes_and_fails_in_one_line() {
    let dir = temp_dir("download");
    let name = "halfcheetah-medium-expert-v2";
    let file = "halfcheetah_medium_expert-v2.hdf5";
    write_state_dataset(&dir.join("source").join(file), 200);
    let body = std::fs::read(dir.join("source").join(file)).unwrap();
    let target = format!("/{file}");
    let host = |mode: Mode| {
        let mut r = route(&target, body.clone());
        r.mode = mode;
        mock_host(move |_| vec![r])
    };
    let d4rl = |base: &str, name: &str, out: &Path| {
        download(("VBPR_D4RL_URL", base), &["--dataset", name], out)
    };

    // A whole download, byte for byte, that `vbpr inspect` reads as a D4RL file.
    let (base, _) = host(Mode::Serve);
    let whole = dir.join("whole");
    ok(&d4rl(&base, name, &whole));
    assert_eq!(std::fs::read(whole.join(file)).unwrap(), body);
    assert!(!whole.join(format!("{file}.part")).exists());
    ok(&vbpr()
        .args(["inspect", "--dataset", name, "--data-dir"])
        .arg(&whole)
        .output()
        .unwrap());
    // Complete already: nothing is fetched again.
    let (quiet_base, seen) = host(Mode::Serve);
    assert!(ok(&d4rl(&quiet_base, name, &whole)).contains("complete already"));
    assert!(seen.lock().unwrap().is_empty());

    // Cut off half way: the retry asks for the rest with a Range and the bytes are the source's.
    let (cut_base, seen) = host(Mode::CutOnce);
    let resumed = dir.join("resumed");
    ok(&d4rl(&cut_base, name, &resumed));
    assert_eq!(std::fs::read(resumed.join(file)).unwrap(), body);
    assert_eq!(
        *seen.lock().unwrap(),
        vec![target.clone(), format!("{target} range")],
        "one cut transfer, one resumed with a Range"
    );

    // A file cut short under its final name (no record of vbpr fetching it: an older or
    // another tool's download): its size asked with HEAD, it is resumed with a Range and ends
    // byte for byte — and then recorded, so the next run finds it complete.
    let (base_cut, seen) = host(Mode::Serve);
    let cut_final = dir.join("cut-final");
    std::fs::create_dir_all(&cut_final).unwrap();
    std::fs::write(cut_final.join(file), &body[..body.len() / 3]).unwrap();
    ok(&d4rl(&base_cut, name, &cut_final));
    assert_eq!(std::fs::read(cut_final.join(file)).unwrap(), body);
    assert_eq!(*seen.lock().unwrap(), vec![format!("{target} range")]);
    assert!(ok(&d4rl(&base_cut, name, &cut_final)).contains("complete already"));

    // A `.part` left by a killed download (Ctrl-C): the next run asks only for the rest.
    let (base2, seen) = host(Mode::Serve);
    let killed = dir.join("killed");
    std::fs::create_dir_all(&killed).unwrap();
    std::fs::write(killed.join(format!("{file}.part")), &body[..1000]).unwrap();
    let said = ok(&d4rl(&base2, name, &killed));
    assert!(said.contains("(resumed after 1000)"), "{said}");
    assert_eq!(std::fs::read(killed.join(file)).unwrap(), body);
    assert_eq!(*seen.lock().unwrap(), vec![format!("{target} range")]);

    // A host that ignores Range: a `.part` of other bytes is overwritten from the start.
    let (no_range, _) = host(Mode::NoRange);
    let restarted = dir.join("no-range");
    std::fs::create_dir_all(&restarted).unwrap();
    std::fs::write(restarted.join(format!("{file}.part")), vec![7u8; 1000]).unwrap();
    let said = ok(&d4rl(&no_range, name, &restarted));
    assert!(!said.contains("resumed"), "{said}");
    assert_eq!(std::fs::read(restarted.join(file)).unwrap(), body);

    // A host that answers a Range with the wrong bytes (206 from 0): caught by its
    // Content-Range, fetched again from the start.
    let (wrong, seen) = host(Mode::WrongRangeOnce);
    let misplaced = dir.join("wrong-range");
    std::fs::create_dir_all(&misplaced).unwrap();
    std::fs::write(misplaced.join(format!("{file}.part")), &body[..1000]).unwrap();
    ok(&d4rl(&wrong, name, &misplaced));
    assert_eq!(std::fs::read(misplaced.join(file)).unwrap(), body);
    assert_eq!(
        *seen.lock().unwrap(),
        vec![format!("{target} range"), target.clone()]
    );

    // A `.part` holding the whole file (killed before the rename): the size HEAD gives says it
    // is complete, so nothing is transferred; one longer than the host's file is refetched.
    let (base4, seen) = host(Mode::Serve);
    let whole_part = dir.join("whole-part");
    std::fs::create_dir_all(&whole_part).unwrap();
    std::fs::write(whole_part.join(format!("{file}.part")), &body).unwrap();
    ok(&d4rl(&base4, name, &whole_part));
    assert_eq!(std::fs::read(whole_part.join(file)).unwrap(), body);
    assert_eq!(seen.lock().unwrap().len(), 0);
    let (base5, seen) = host(Mode::Serve);
    let long_part = dir.join("long-part");
    std::fs::create_dir_all(&long_part).unwrap();
    let mut longer = body.clone();
    longer.extend_from_slice(b"not the host's bytes");
    std::fs::write(long_part.join(format!("{file}.part")), &longer).unwrap();
    ok(&d4rl(&base5, name, &long_part));
    assert_eq!(std::fs::read(long_part.join(file)).unwrap(), body);
    // Longer than the size HEAD gave: dropped before any Range is asked.
    assert_eq!(*seen.lock().unwrap(), vec![target.clone()]);

    // SIGTERM mid-transfer (a slow link): exit 75 with the command that resumes, the bytes so
    // far kept in the `.part`; the same command then fetches only the rest.
    let (slow, seen) = host(Mode::Trickle);
    let stopped = dir.join("stopped");
    let child = vbpr()
        .args(["download", "--dataset", name, "--quiet", "--data-dir"])
        .arg(&stopped)
        .env("VBPR_D4RL_URL", &slow)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let part = stopped.join(format!("{file}.part"));
    let t0 = std::time::Instant::now();
    while std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0) < 8192 {
        assert!(t0.elapsed().as_secs() < 20, "no bytes arrived");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // A second download of the same file meanwhile: refused in one line, the first untouched.
    let err = failed(&d4rl(&slow, name, &stopped));
    assert!(
        err.contains("another vbpr download") && err.contains(&child.id().to_string()),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(75), "{err}");
    assert!(
        err.contains("stopped by SIGTERM") && err.contains("vbpr download"),
        "{err}"
    );
    let kept = std::fs::metadata(&part).unwrap().len() as usize;
    assert!(kept > 0 && kept < body.len(), "{kept}");
    assert_eq!(&std::fs::read(&part).unwrap()[..], &body[..kept]);
    assert!(!stopped.join(file).exists());
    let (base6, seen2) = host(Mode::Serve);
    let said = ok(&d4rl(&base6, name, &stopped));
    assert!(said.contains(&format!("(resumed after {kept})")), "{said}");
    assert_eq!(std::fs::read(stopped.join(file)).unwrap(), body);
    assert_eq!(*seen2.lock().unwrap(), vec![format!("{target} range")]);
    assert!(!stopped.join(format!("{file}.part.lock")).exists());
    drop(seen);

    // A host without the file: one line naming the URL and the 404.
    let (missing, _) = mock_host(|_| vec![route("/other.hdf5", body.clone())]);
    let err = failed(&d4rl(&missing, name, &dir.join("missing")));
    assert!(err.contains("404") && err.contains(file), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    // A full disk: the `.part` is /dev/full, whose writes fail with ENOSPC; one line, no retry,
    // nothing under the final name.
    let full = dir.join("full");
    std::fs::create_dir_all(&full).unwrap();
    std::os::unix::fs::symlink("/dev/full", full.join(format!("{file}.part"))).unwrap();
    let (base3, seen) = host(Mode::Serve);
    let err = failed(&d4rl(&base3, name, &full));
    assert!(
        err.contains("cannot write") && err.contains("No space left"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert_eq!(seen.lock().unwrap().len(), 1, "a full disk was retried");
    assert!(!full.join(file).exists());

    // A stalled host: the timeout, the retries, and where the partial bytes wait.
    let (stalled, _) = host(Mode::Stall);
    let err = failed(&d4rl(&stalled, name, &dir.join("stalled")));
    assert!(err.contains("gave up after 2 attempts"), "{err}");
    assert!(
        !dir.join("stalled").join(file).exists(),
        "a stalled file took its name"
    );
    // SIGTERM while the link stalls (headers sent, then no byte): stopped at once — the read
    // blocks on a thread of its own — not after the 60 s read timeout.
    let (stalled_again, _) = host(Mode::Stall);
    let stall_dir = dir.join("stalled-stop");
    let child = vbpr()
        .args(["download", "--dataset", name, "--quiet", "--data-dir"])
        .arg(&stall_dir)
        .env("VBPR_D4RL_URL", &stalled_again)
        .env("VBPR_DOWNLOAD_TIMEOUT", "60")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let part = stall_dir.join(format!("{file}.part"));
    let t0 = std::time::Instant::now();
    while !part.exists() {
        assert!(t0.elapsed().as_secs() < 20, "the transfer never started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    let t = std::time::Instant::now();
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    let waited = t.elapsed();
    assert_eq!(
        out.status.code(),
        Some(75),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(waited.as_secs_f64() < 3.0, "stopped after {waited:?}");
    assert!(part.exists(), "the .part was not kept");
    assert!(
        !stall_dir.join(format!("{file}.part.lock")).exists(),
        "the lock file was left"
    );

    // Not a D4RL name: the closest ones.
    let err = failed(&d4rl(
        &base,
        "halfcheetah-medium-expret-v2",
        &dir.join("typo"),
    ));
    assert!(
        err.contains("closest: halfcheetah-medium-expert-v2"),
        "{err}"
    );
}

/// The hub's tree entry for a file kept in LFS (`lfs.oid` its sha256) or in git (`oid` its
/// blob id).
fn tree_entry(path: &str, body: &[u8], lfs: bool) -> serde_json::Value {
    let mut blob = sha1::Sha1::new();
    blob.update(format!("blob {}\0", body.len()).as_bytes());
    blob.update(body);
    let oid = hex(&blob.finalize());
    if lfs {
        let sha = hex(&sha2::Sha256::digest(body));
        serde_json::json!({"type": "file", "oid": oid, "size": body.len(), "path": path,
            "lfs": {"oid": sha, "size": body.len(), "pointerSize": 134}})
    } else {
        serde_json::json!({"type": "file", "oid": oid, "size": body.len(), "path": path})
    }
}

/// The hub's tree listing of V-D4RL folder `folder` in `conglu/vd4rl`: `files` (name, bytes),
/// each in LFS.
fn vd4rl_listing(folder: &str, files: &[(&str, &[u8])]) -> Route {
    let entries: Vec<serde_json::Value> = files
        .iter()
        .map(|(name, body)| tree_entry(&format!("{folder}/{name}"), body, true))
        .collect();
    route(
        &format!("/api/datasets/conglu/vd4rl/tree/main/{folder}"),
        json(serde_json::Value::Array(entries)),
    )
}

/// The file downloads (`/resolve/` requests) a mock hub saw.
fn file_requests(seen: &Mutex<Vec<String>>) -> Vec<String> {
    let seen = seen.lock().unwrap();
    seen.iter()
        .filter(|t| t.contains("/resolve/"))
        .cloned()
        .collect()
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn json(v: serde_json::Value) -> Vec<u8> {
    serde_json::to_vec(&v).unwrap()
}

/// `HF_ENDPOINT=<mock hub> vbpr download --dataset cheetah_run_medium_expert` writes the
/// folder's shards byte for byte (a listing over two pages), `vbpr inspect` reads them, a cut
/// transfer resumes, a corrupt file is caught by its sha256 and never takes its name, a second
/// download fetches nothing, a name the hub lacks is one line with the closest names it has.
#[test]
fn vd4rl_download_from_a_mock_hub_is_checked_resumed_and_read() {
    let dir = temp_dir("download-vd4rl");
    let source = dir.join("synth");
    ok(&vbpr()
        .args([
            "synth",
            "--shards",
            "2",
            "--episodes-per-shard",
            "2",
            "--rows-per-episode",
            "30",
            "--out",
        ])
        .arg(&source)
        .output()
        .unwrap());
    let shard = |i: usize| std::fs::read(source.join(format!("{i}_synthetic.hdf5"))).unwrap();
    let folder = "vd4rl/main/cheetah_run/medium_expert/84px";
    let tree = format!("/api/datasets/conglu/vd4rl/tree/main/{folder}");
    let file_route =
        |i: usize| format!("/datasets/conglu/vd4rl/resolve/main/{folder}/{i}_synthetic.hdf5");
    let hub = |second: Route| {
        let (tree, first) = (tree.clone(), route(&file_route(0), shard(0)));
        mock_host(move |base| {
            let mut page1 = route(
                &tree,
                json(serde_json::json!([tree_entry(
                    &format!("{folder}/0_synthetic.hdf5"),
                    &shard(0),
                    true
                )])),
            );
            page1.link = Some(format!("{base}{tree}?cursor=2"));
            let page2 = route(
                &format!("{tree}?cursor=2"),
                json(serde_json::json!([tree_entry(
                    &format!("{folder}/1_synthetic.hdf5"),
                    &shard(1),
                    true
                )])),
            );
            let whole = route(
                "/api/datasets/conglu/vd4rl/tree/main/vd4rl?recursive=true",
                json(serde_json::json!([
                    tree_entry(&format!("{folder}/0_synthetic.hdf5"), &shard(0), true),
                    tree_entry(&format!("{folder}/1_synthetic.hdf5"), &shard(1), true),
                    tree_entry("vd4rl/multitask/x/84px/a.hdf5", b"x", true),
                ])),
            );
            vec![page1, page2, whole, first, second]
        })
    };
    let name = "cheetah_run_medium_expert";
    let hf = |base: &str, args: &[&str], out: &Path| download(("HF_ENDPOINT", base), args, out);
    let data = dir.join("data-root");
    let shards = data.join("main/cheetah_run/medium_expert/84px");

    // The second shard is cut off once: the download resumes it with a Range.
    let mut cut = route(&file_route(1), shard(1));
    cut.mode = Mode::CutOnce;
    let (base, seen) = hub(cut);
    let dry = ok(&hf(&base, &["--dataset", name, "--dry-run"], &data));
    assert!(
        dry.contains("2 files") && dry.contains(&format!("{} bytes", shard(1).len())),
        "{dry}"
    );
    assert!(!shards.exists(), "a dry run wrote files");
    let said = ok(&hf(&base, &["--dataset", name, "--jobs", "2"], &data));
    assert!(said.contains("2 files fetched"), "{said}");
    for i in 0..2 {
        assert_eq!(
            std::fs::read(shards.join(format!("{i}_synthetic.hdf5"))).unwrap(),
            shard(i)
        );
    }
    let log = seen.lock().unwrap().clone();
    assert!(
        log.contains(&format!("{tree}?cursor=2")),
        "the second page was not read: {log:?}"
    );
    assert!(log.contains(&format!("{} range", file_route(1))), "{log:?}");
    let inspect = ok(&vbpr()
        .args(["inspect", "--dataset", name, "--data-dir"])
        .arg(&data)
        .output()
        .unwrap());
    assert!(
        inspect.contains("2 shard(s)") && inspect.contains("(4 episodes, 120 rows)"),
        "{inspect}"
    );

    // With the progress bars drawn (not --quiet): the same bytes.
    let (base_bars, _) = hub(route(&file_route(1), shard(1)));
    let drawn = dir.join("bars");
    ok(&vbpr()
        .args(["download", "--dataset", name, "--data-dir"])
        .arg(&drawn)
        .env("HF_ENDPOINT", &base_bars)
        .output()
        .unwrap());
    assert_eq!(
        std::fs::read(drawn.join("main/cheetah_run/medium_expert/84px/1_synthetic.hdf5")).unwrap(),
        shard(1)
    );

    // Complete already: only the listing is read, no file.
    let (base, seen) = hub(route(&file_route(1), shard(1)));
    assert!(ok(&hf(&base, &["--dataset", name], &data)).contains("0 files fetched"));
    assert!(
        seen.lock().unwrap().iter().all(|t| t.starts_with("/api/")),
        "{:?}",
        seen.lock().unwrap()
    );

    // A corrupt second shard (a byte flipped in transit): caught by the listed sha256, removed,
    // fetched again, given up on; no file under its name, no part left to resume from.
    let mut bad = shard(1);
    let mid = bad.len() / 2;
    bad[mid] ^= 0xff;
    let (base, seen) = hub(route(&file_route(1), bad));
    let corrupt = dir.join("corrupt");
    let err = failed(&hf(&base, &["--dataset", name], &corrupt));
    let tries = seen
        .lock()
        .unwrap()
        .iter()
        .filter(|t| **t == file_route(1))
        .count();
    assert_eq!(tries, 2, "a corrupt file is fetched again (retries 1)");
    assert!(
        err.contains("checksum mismatch") && err.contains("sha256"),
        "{err}"
    );
    let dest = corrupt.join("main/cheetah_run/medium_expert/84px/1_synthetic.hdf5");
    assert!(!dest.exists() && !dest.with_extension("hdf5.part").exists());

    // A folder the hub lacks: one line, and the closest names the hub has.
    let (base, _) = hub(route(&file_route(1), shard(1)));
    let err = failed(&hf(
        &base,
        &["--dataset", "cheetah_run_medium"],
        &dir.join("none"),
    ));
    assert!(
        err.contains("no folder") && err.contains("closest on the hub: cheetah_run_medium_expert"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // The hub's names (its multitask folder has none).
    let listed = ok(&vbpr()
        .args(["download", "--list", "v-d4rl"])
        .env("HF_ENDPOINT", &base)
        .output()
        .unwrap());
    assert_eq!(listed.trim(), name);
    // Every source: D4RL's names and the hub's, and Minari's remote (absent here: a 404 for its
    // listing) reported without hiding the others.
    let all = vbpr()
        .args(["download", "--list"])
        .env("HF_ENDPOINT", &base)
        .env("VBPR_DOWNLOAD_RETRIES", "0")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&all.stdout);
    assert!(
        text.contains("d4rl\thalfcheetah-medium-expert-v2"),
        "{text}"
    );
    assert!(text.contains(&format!("v-d4rl\t{name}")), "{text}");
    let err = String::from_utf8_lossy(&all.stderr);
    assert!(
        !all.status.success() && err.contains("could not list minari"),
        "{err}"
    );
    // A hub that is down: retried, then one line naming it.
    let closed = TcpListener::bind("127.0.0.1:0").unwrap();
    let down = format!("http://{}", closed.local_addr().unwrap());
    drop(closed);
    let err = failed(&hf(&down, &["--dataset", name], &dir.join("down")));
    assert!(
        err.contains("the hub cannot be reached") && err.contains("gave up after 2 attempts"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // A pixel dataset not on disk names the download command.
    let err = failed(
        &vbpr()
            .args(["inspect", "--dataset", "walker_walk_expert", "--data-dir"])
            .arg(&data)
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("`vbpr download --dataset walker_walk_expert --data-dir"),
        "{err}"
    );
}

/// `vbpr download --dataset mujoco/halfcheetah/expert-v0` from a mock of Minari's remote (the
/// hub repo `farama-minari/mujoco`, the dataset's folder `halfcheetah/expert-v0/`): the
/// dataset `vbpr convert` wrote, byte for byte, checked by sha256 (main_data.hdf5, in LFS) and
/// by git's blob id (metadata.json, in git), under the Minari root as `minari download` lays it
/// out, and readable there; the remote's listing; an id it lacks.
#[test]
fn minari_download_from_a_mock_remote_lands_where_minari_keeps_it() {
    let dir = temp_dir("download-minari");
    let d4rl = dir.join("halfcheetah_expert-v5.hdf5");
    write_state_dataset(&d4rl, 60);
    let id = "mujoco/halfcheetah/expert-v0";
    let src = dir.join("source");
    ok(&vbpr()
        .args(["convert", "--to", "minari", "--id", id, "--out"])
        .arg(&src)
        .arg(&d4rl)
        .output()
        .unwrap());
    let files = ["data/main_data.hdf5", "data/metadata.json"];
    let body = |f: &str| std::fs::read(src.join(id).join(f)).unwrap();
    // What the remote serves for each file (`served`) against what its listing says (`body`).
    let remote = |listed: &dyn Fn(&str) -> Vec<u8>, served: &dyn Fn(&str) -> Vec<u8>| {
        mock_host(|_| {
            let mut routes = vec![
            route(
                "/api/datasets/farama-minari/mujoco/tree/main/halfcheetah/expert-v0?recursive=true",
                json(serde_json::json!([
                    tree_entry(
                        &format!("halfcheetah/expert-v0/{}", files[0]),
                        &listed(files[0]),
                        true
                    ),
                    tree_entry(
                        &format!("halfcheetah/expert-v0/{}", files[1]),
                        &listed(files[1]),
                        false
                    ),
                ])),
            ),
            route(
                "/api/datasets?author=farama-minari",
                json(
                    serde_json::json!([{"id": "farama-minari/mujoco"}, {"id": "farama-minari/other"}]),
                ),
            ),
            route(
                "/datasets/farama-minari/mujoco/resolve/main/namespace_metadata.json",
                json(serde_json::json!({"datasets": [id, "mujoco/hopper/expert-v0"]})),
            ),
        ];
            for f in files {
                routes.push(route(
                    &format!(
                        "/datasets/farama-minari/mujoco/resolve/main/halfcheetah/expert-v0/{f}"
                    ),
                    served(f),
                ));
            }
            routes
        })
    };
    // A git-stored file (no LFS sha256: its check is git's blob sha1) served with one byte
    // changed, at the listed size: refused, naming the file and the check, and nothing kept
    // under the final name.
    let (bad, _) = remote(&body, &|f: &str| {
        let mut b = body(f);
        if f.ends_with("metadata.json") {
            let i = b.iter().position(|&c| c == b':').unwrap() + 1;
            b[i] = if b[i] == b' ' { b'\t' } else { b' ' };
        }
        b
    });
    let bad_root = dir.join("minari-bad");
    let err = failed(&download(
        ("HF_ENDPOINT", &bad),
        &["--dataset", id],
        &bad_root,
    ));
    assert!(
        err.contains("metadata.json") && err.contains("git blob sha1"),
        "{err}"
    );
    assert!(!bad_root.join(id).join(files[1]).exists(), "{err}");
    // A host serving another size than its listing says: an error naming both, nothing kept
    // (fetching again would not help).
    let (longer, _) = remote(&body, &|f: &str| {
        let mut b = body(f);
        if f.ends_with("main_data.hdf5") {
            b.extend_from_slice(b"tail");
        }
        b
    });
    let long_root = dir.join("minari-long");
    let err = failed(&download(
        ("HF_ENDPOINT", &longer),
        &["--dataset", id],
        &long_root,
    ));
    let (listed_len, served_len) = (body(files[0]).len(), body(files[0]).len() + 4);
    assert!(
        err.contains(&format!(
            "serves {served_len} bytes where its listing says {listed_len}"
        )),
        "{err}"
    );
    assert!(!long_root.join(id).join(files[0]).exists(), "{err}");
    // The download pinned to main's commit: the tree and every file read at that commit (a
    // host serving only that commit's paths would 404 anything read at `main`).
    let sha = "0123456789abcdef0123456789abcdef01234567";
    let (pinned, seen_pin) = mock_host(|_| {
        let repo = "farama-minari/mujoco";
        let mut routes = vec![
            route(
                &format!("/api/datasets/{repo}/revision/main"),
                json(serde_json::json!({"id": repo, "sha": sha})),
            ),
            route(
                &format!("/api/datasets/{repo}/tree/{sha}/halfcheetah/expert-v0?recursive=true"),
                json(serde_json::Value::Array(
                    files
                        .iter()
                        .map(|f| {
                            let path = format!("halfcheetah/expert-v0/{f}");
                            tree_entry(&path, &body(f), f.ends_with(".hdf5"))
                        })
                        .collect(),
                )),
            ),
            route(
                &format!("/datasets/{repo}/resolve/{sha}/namespace_metadata.json"),
                json(serde_json::json!({"datasets": [id]})),
            ),
        ];
        for f in files {
            routes.push(route(
                &format!("/datasets/{repo}/resolve/{sha}/halfcheetah/expert-v0/{f}"),
                body(f),
            ));
        }
        routes
    });
    let pin_root = dir.join("minari-pinned");
    ok(&download(
        ("HF_ENDPOINT", &pinned),
        &["--dataset", id],
        &pin_root,
    ));
    for f in files {
        assert_eq!(
            std::fs::read(pin_root.join(id).join(f)).unwrap(),
            body(f),
            "{f}"
        );
    }
    let resolved = file_requests(&seen_pin);
    assert!(
        resolved.len() == 3 && resolved.iter().all(|t| t.contains(sha)),
        "{resolved:?}"
    );

    // A listing larger than the disk's free space: refused before any byte, with both numbers.
    let huge = 1_000_000_000_000_000u64;
    let (big, seen_big) = mock_host(|_| {
        vec![route(
            "/api/datasets/farama-minari/mujoco/tree/main/halfcheetah/expert-v0?recursive=true",
            json(serde_json::json!([{
                "type": "file", "oid": "0".repeat(40), "size": huge,
                "path": "halfcheetah/expert-v0/data/main_data.hdf5",
                "lfs": {"oid": "0".repeat(64), "size": huge, "pointerSize": 134}
            }])),
        )]
    });
    let err = failed(&download(
        ("HF_ENDPOINT", &big),
        &["--dataset", id],
        &dir.join("minari-huge"),
    ));
    assert!(
        err.contains(&format!("needs {huge} more bytes")) && err.contains("free ("),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        seen_big
            .lock()
            .unwrap()
            .iter()
            .all(|t| !t.contains("/resolve/")),
        "a byte was fetched"
    );
    let (base, _) = remote(&body, &body);
    let root = dir.join("minari-root");
    let said = ok(&download(("HF_ENDPOINT", &base), &["--dataset", id], &root));
    // The dataset's two files and the namespace's metadata.
    assert!(said.contains("3 files fetched"), "{said}");
    for f in files {
        assert_eq!(
            std::fs::read(root.join(id).join(f)).unwrap(),
            body(f),
            "{f}"
        );
    }
    // Real Minari (0.5.4, the test venv's) lists the dataset and its namespace, as it does
    // for one `minari download` fetched.
    let listed = std::process::Command::new(python())
        .args([
            "-c",
            "import json, minari\n\
             print(json.dumps([sorted(minari.list_local_datasets()), \
             sorted(minari.namespace.list_local_namespaces())]))",
        ])
        .env("MINARI_DATASETS_PATH", &root)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&listed.stdout);
    assert!(
        listed.status.success(),
        "{}",
        String::from_utf8_lossy(&listed.stderr)
    );
    let (datasets, namespaces): (Vec<String>, Vec<String>) =
        serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    assert_eq!(datasets, [id], "{stdout}");
    assert_eq!(namespaces, ["mujoco"], "{stdout}");
    let inspect = ok(&vbpr()
        .args(["inspect", "--obs", "state", "--dataset", id])
        .env("MINARI_DATASETS_PATH", &root)
        .output()
        .unwrap());
    assert!(
        inspect.contains("Minari")
            && inspect.contains("128 transitions")
            && inspect.contains("3 episodes"),
        "{inspect}"
    );

    let listed = ok(&vbpr()
        .args(["download", "--list", "minari"])
        .env("HF_ENDPOINT", &base)
        .output()
        .unwrap());
    assert_eq!(
        listed.split_whitespace().collect::<Vec<_>>(),
        [id, "mujoco/hopper/expert-v0"]
    );

    let err = failed(&download(
        ("HF_ENDPOINT", &base),
        &["--dataset", "mujoco/halfcheetah/expret-v0"],
        &dir.join("none"),
    ));
    assert!(
        err.contains(&format!("closest on the remote: {id}")),
        "{err}"
    );
    // A Minari id not on disk names the download command.
    let err = failed(
        &vbpr()
            .args([
                "inspect",
                "--obs",
                "state",
                "--dataset",
                "mujoco/walker2d/expert-v0",
            ])
            .env("MINARI_DATASETS_PATH", dir.join("empty"))
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("`vbpr download --dataset mujoco/walker2d/expert-v0`"),
        "{err}"
    );

    // metadata.json changed upstream (the listing's size and git blob id with it): the copy
    // vbpr fetched is fetched again; the data file, unchanged, is not.
    let changed = |f: &str| {
        let b = body(f);
        if f.ends_with("metadata.json") {
            let text = String::from_utf8(b).unwrap();
            text.replacen('{', "{\"vbpr_test_edit\": 1, ", 1)
                .into_bytes()
        } else {
            b
        }
    };
    let (moved_on, seen) = remote(&changed, &changed);
    let out = download(("HF_ENDPOINT", &moved_on), &["--dataset", id], &root);
    ok(&out);
    let warned = String::from_utf8_lossy(&out.stderr);
    assert!(warned.contains("changed since vbpr fetched it"), "{warned}");
    assert_eq!(
        std::fs::read(root.join(id).join(files[1])).unwrap(),
        changed(files[1])
    );
    let fetched = file_requests(&seen);
    assert!(
        fetched.len() == 1 && fetched[0].ends_with("metadata.json"),
        "{fetched:?}"
    );
    // A file changed on disk since vbpr fetched it is never overwritten: an error saying so.
    let data_file = root.join(id).join(files[0]);
    let mut edited = std::fs::read(&data_file).unwrap();
    edited.push(0);
    std::fs::write(&data_file, &edited).unwrap();
    let err = failed(&download(
        ("HF_ENDPOINT", &moved_on),
        &["--dataset", id],
        &root,
    ));
    assert!(
        err.contains("changed on disk since vbpr fetched it"),
        "{err}"
    );
    assert_eq!(std::fs::read(&data_file).unwrap(), edited);

    // A byte changed in place (the size the host lists): taken as complete, but `--verify`
    // re-checks the checksum and names the file.
    edited.pop();
    std::fs::write(&data_file, &edited).unwrap();
    let meta = root.join(id).join(files[1]);
    let mut flipped = std::fs::read(&meta).unwrap();
    let at = flipped.iter().position(|&c| c == b':').unwrap() + 1;
    flipped[at] = if flipped[at] == b' ' { b'\t' } else { b' ' };
    std::fs::write(&meta, &flipped).unwrap();
    let said = ok(&download(
        ("HF_ENDPOINT", &moved_on),
        &["--dataset", id],
        &root,
    ));
    assert!(said.contains("complete already"), "{said}");
    let err = failed(&download(
        ("HF_ENDPOINT", &moved_on),
        &["--dataset", id, "--verify"],
        &root,
    ));
    assert!(
        err.contains("metadata.json") && err.contains("git blob sha1"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&meta).unwrap(),
        flipped,
        "--verify overwrote it"
    );
}

/// `$HF_TOKEN` goes to the hub as `Authorization: Bearer` on every request — the listing and
/// each file — and follows a redirect within the hub (the same host), but never one to another
/// host (the hub's CDN: a token there would leak to a third party); a transfer cut at the CDN
/// resumes with a Range request through the same redirect, still without the token.
#[test]
fn the_token_reaches_the_hub_and_its_own_redirects_but_never_another_host() {
    let dir = temp_dir("download-token");
    let source = dir.join("synth");
    ok(&vbpr()
        .args([
            "synth",
            "--shards",
            "2",
            "--episodes-per-shard",
            "1",
            "--rows-per-episode",
            "30",
            "--out",
        ])
        .arg(&source)
        .output()
        .unwrap());
    let shard = |i: usize| std::fs::read(source.join(format!("{i}_synthetic.hdf5"))).unwrap();
    let folder = "vd4rl/main/cheetah_run/medium_expert/84px";
    let resolve =
        |i: usize| format!("/datasets/conglu/vd4rl/resolve/main/{folder}/{i}_synthetic.hdf5");
    // The CDN: another host name for this machine.
    let (cdn, cdn_seen, cdn_auth) = mock_host_at("localhost", |_| {
        let mut cut = route("/cdn/1_synthetic.hdf5", shard(1));
        cut.mode = Mode::CutOnce;
        vec![cut]
    });
    let (hub, hub_seen, hub_auth) = mock_host_at("127.0.0.1", |base| {
        let tree = vd4rl_listing(
            folder,
            &[
                ("0_synthetic.hdf5", &shard(0)),
                ("1_synthetic.hdf5", &shard(1)),
            ],
        );
        let mut within = route(&resolve(0), Vec::new());
        within.redirect = Some(format!("{base}/same-host/0_synthetic.hdf5"));
        let mut away = route(&resolve(1), Vec::new());
        away.redirect = Some(format!("{cdn}/cdn/1_synthetic.hdf5"));
        vec![
            tree,
            within,
            away,
            route("/same-host/0_synthetic.hdf5", shard(0)),
        ]
    });
    let data = dir.join("data-root");
    let out = vbpr()
        .args([
            "download",
            "--dataset",
            "cheetah_run_medium_expert",
            "--quiet",
            "--data-dir",
        ])
        .arg(&data)
        .env("HF_ENDPOINT", &hub)
        .env("HF_TOKEN", "hf_secret")
        .env("VBPR_DOWNLOAD_TIMEOUT", "2")
        .env("VBPR_DOWNLOAD_RETRIES", "1")
        .output()
        .unwrap();
    ok(&out);
    let shards = data.join("main/cheetah_run/medium_expert/84px");
    for i in 0..2 {
        assert_eq!(
            std::fs::read(shards.join(format!("{i}_synthetic.hdf5"))).unwrap(),
            shard(i)
        );
    }
    let hub_auth = hub_auth.lock().unwrap().clone();
    let hub_seen = hub_seen.lock().unwrap().clone();
    // Every request the hub saw carried the token: the listing, both files (shard 1 twice:
    // the cut transfer and its resume), the file it redirected within itself.
    assert!(hub_auth.len() >= 5, "{hub_auth:?}");
    for entry in &hub_auth {
        if !entry.contains("/revision/") {
            assert!(entry.ends_with(" Bearer hf_secret"), "{hub_auth:?}");
        }
    }
    assert!(
        hub_auth
            .iter()
            .any(|e| e.starts_with("/same-host/0_synthetic.hdf5 ")),
        "{hub_auth:?}"
    );
    assert!(
        hub_seen.contains(&format!("{} range", resolve(1))),
        "{hub_seen:?}"
    );
    // The CDN: two transfers (cut, then resumed from a byte on), neither with the token.
    assert_eq!(
        *cdn_seen.lock().unwrap(),
        vec![
            "/cdn/1_synthetic.hdf5".to_string(),
            "/cdn/1_synthetic.hdf5 range".to_string()
        ]
    );
    for entry in cdn_auth.lock().unwrap().iter() {
        assert!(
            entry.ends_with(" none"),
            "the token reached the CDN: {entry}"
        );
    }
}

/// A file under a dataset's name that vbpr did not fetch, of another size than the host lists
/// (a user's own copy, another tool's partial one): never overwritten — one line naming it and
/// both sizes, the bytes kept, nothing fetched for it.
#[test]
fn a_file_vbpr_did_not_fetch_is_never_overwritten() {
    let dir = temp_dir("download-foreign");
    let body = b"the hub's shard, 31 bytes long.".to_vec();
    let folder = "vd4rl/main/cheetah_run/medium_expert/84px";
    let (hub, seen) = mock_host(|_| {
        vec![
            vd4rl_listing(folder, &[("0_synthetic.hdf5", &body)]),
            route(
                &format!("/datasets/conglu/vd4rl/resolve/main/{folder}/0_synthetic.hdf5"),
                body.clone(),
            ),
        ]
    });
    let data = dir.join("data-root");
    let mine = data.join("main/cheetah_run/medium_expert/84px/0_synthetic.hdf5");
    std::fs::create_dir_all(mine.parent().unwrap()).unwrap();
    std::fs::write(&mine, b"my own copy").unwrap();
    let err = failed(&download(
        ("HF_ENDPOINT", &hub),
        &["--dataset", "cheetah_run_medium_expert"],
        &data,
    ));
    assert!(
        err.contains(&mine.display().to_string())
            && err.contains("already there with 11 bytes where the host has 31"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert_eq!(std::fs::read(&mine).unwrap(), b"my own copy");
    assert!(
        file_requests(&seen).is_empty(),
        "{:?}",
        file_requests(&seen)
    );
}
