//! `vbpr download` against a local mock of D4RL's host (a plain HTTP server on 127.0.0.1 started
//! here, serving a D4RL file written by vbpr's writer, with Range support): a whole download
//! byte for byte that `vbpr inspect` then reads, one cut off mid-transfer and resumed, a name
//! the host lacks (404), a stalled server hitting the timeout, a name that is no D4RL file, and
//! a second download that fetches nothing.

mod common;

use common::*;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// What the mock host does with each request for the file.
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Serve,
    /// The first response sends half the bytes and closes the connection.
    CutOnce,
    /// Headers, then nothing.
    Stall,
}

/// A one-file D4RL host on 127.0.0.1: `/<file>` serves `body` (Range `bytes=N-` answered with
/// 206), anything else is 404. Returns its base URL and the count of requests it saw.
fn mock_host(file: &str, body: Vec<u8>, mode: Mode) -> (String, Arc<AtomicUsize>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let seen = Arc::new(AtomicUsize::new(0));
    let (file, seen2) = (format!("/{file}"), seen.clone());
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let n = seen2.fetch_add(1, Ordering::SeqCst);
            serve(stream, &file, &body, mode, n);
        }
    });
    (base, seen)
}

fn serve(mut stream: TcpStream, file: &str, body: &[u8], mode: Mode, n: usize) {
    let mut reader = BufReader::new(stream.try_clone().unwrap());
    let mut request = String::new();
    reader.read_line(&mut request).unwrap();
    let path = request.split_whitespace().nth(1).unwrap_or("").to_string();
    let mut from = 0usize;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
            break;
        }
        if let Some(r) = line.to_ascii_lowercase().strip_prefix("range: bytes=") {
            from = r.trim().trim_end_matches('-').parse().unwrap();
        }
    }
    if path != file {
        let _ = stream.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n");
        return;
    }
    let rest = &body[from..];
    let status = if from > 0 {
        "206 Partial Content"
    } else {
        "200 OK"
    };
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Length: {}\r\nAccept-Ranges: bytes\r\nConnection: close\r\n\r\n",
        rest.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    match mode {
        Mode::Stall => std::thread::sleep(std::time::Duration::from_secs(30)),
        Mode::CutOnce if n == 0 => {
            let _ = stream.write_all(&rest[..rest.len() / 2]);
        }
        _ => {
            let _ = stream.write_all(rest);
        }
    }
}

fn download(base: &str, dataset: &str, dir: &Path) -> std::process::Output {
    vbpr()
        .args(["download", "--dataset", dataset, "--quiet", "--data-dir"])
        .arg(dir)
        .env("VBPR_D4RL_URL", base)
        .env("VBPR_DOWNLOAD_TIMEOUT", "2")
        .env("VBPR_DOWNLOAD_RETRIES", "1")
        .output()
        .unwrap()
}

#[test]
fn d4rl_download_from_a_mock_host_resumes_and_fails_in_one_line() {
    let dir = temp_dir("download");
    let name = "halfcheetah-medium-expert-v2";
    let file = "halfcheetah_medium_expert-v2.hdf5";
    write_state_dataset(&dir.join("source").join(file), 200);
    let body = std::fs::read(dir.join("source").join(file)).unwrap();

    // A whole download, byte for byte, that `vbpr inspect` reads as a D4RL file.
    let (base, _) = mock_host(file, body.clone(), Mode::Serve);
    let whole = dir.join("whole");
    let out = download(&base, name, &whole);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read(whole.join(file)).unwrap(), body);
    assert!(!whole.join(format!("{file}.part")).exists());
    let inspect = vbpr()
        .args(["inspect", "--dataset", name, "--data-dir"])
        .arg(&whole)
        .output()
        .unwrap();
    assert!(
        inspect.status.success(),
        "{}",
        String::from_utf8_lossy(&inspect.stderr)
    );
    // Complete already: nothing is fetched again.
    let (quiet_base, seen) = mock_host(file, body.clone(), Mode::Serve);
    let out = download(&quiet_base, name, &whole);
    assert!(String::from_utf8_lossy(&out.stdout).contains("complete already"));
    assert_eq!(seen.load(Ordering::SeqCst), 0);

    // Cut off half way: the retry asks for the rest with a Range and the bytes are the source's.
    let (cut_base, seen) = mock_host(file, body.clone(), Mode::CutOnce);
    let resumed = dir.join("resumed");
    let out = download(&cut_base, name, &resumed);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read(resumed.join(file)).unwrap(), body);
    assert_eq!(
        seen.load(Ordering::SeqCst),
        2,
        "one cut transfer, one resumed"
    );
    assert!(
        stdout.contains("resumed after") || stdout.contains("bytes"),
        "{stdout}"
    );

    // A host without the file: one line naming the URL and the 404.
    let (missing, _) = mock_host("other.hdf5", body.clone(), Mode::Serve);
    let out = download(&missing, name, &dir.join("missing"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("404") && err.contains(file),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    // A stalled host: the timeout, the retries, and where the partial bytes wait.
    let (stalled, _) = mock_host(file, body.clone(), Mode::Stall);
    let out = download(&stalled, name, &dir.join("stalled"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("gave up after 2 attempts"),
        "{err}"
    );
    assert!(
        !dir.join("stalled").join(file).exists(),
        "a stalled file took its name"
    );

    // Not a D4RL name: the closest ones.
    let out = download(&base, "halfcheetah-medium-expret-v2", &dir.join("typo"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("closest: halfcheetah-medium-expert-v2"),
        "{err}"
    );
}
