//! The weights cache: downloads from a local HTTP server (127.0.0.1 only), and the real files.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use lightglue_wgpu::weights::pretrained::{Cache, Kind, Pretrained, Source};
use lightglue_wgpu::{DiskWeights, Error, TensorFile, Weights};
use sha2::{Digest, Sha256};

/// A small LightGlue-style checkpoint in torch's zip format: `posenc.Wr.weight` f32 [2, 2]
/// (stored transposed) and `log_assignment.0.r`, which the converter skips.
fn tiny_pth() -> Vec<u8> {
    fn s(p: &mut Vec<u8>, v: &str) {
        p.push(b'X');
        p.extend((v.len() as u32).to_le_bytes());
        p.extend(v.as_bytes());
    }
    let mut p = vec![0x80, 2, b'}', b'('];
    for (name, key, size, stride) in [
        ("posenc.Wr.weight", "0", [2, 2], [1, 2]),
        ("log_assignment.0.r", "1", [1, 1], [1, 1]),
    ] {
        s(&mut p, name);
        p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n((");
        s(&mut p, "storage");
        p.extend(b"ctorch\nFloatStorage\n");
        s(&mut p, key);
        s(&mut p, "cpu");
        p.extend([
            b'K', 4, b't', b'Q', b'K', 0, b'K', size[0], b'K', size[1], 0x86,
        ]);
        p.extend([b'K', stride[0], b'K', stride[1], 0x86, 0x89]);
        p.extend(b"ccollections\nOrderedDict\n)Rt");
        p.push(b'R');
    }
    p.extend(b"u.");
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    for (name, data) in [
        ("tiny/data.pkl", p),
        ("tiny/data/0", f32s(&[1.0, 2.0, 3.0, 4.0])),
        ("tiny/data/1", f32s(&[1.0])),
    ] {
        zip.start_file(name, opts).unwrap();
        zip.write_all(&data).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

fn hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn source(url: String, pth: &[u8]) -> Source {
    Source {
        cache_name: "tiny.safetensors".into(),
        pth_name: "tiny.pth".into(),
        url,
        pth_sha256: hex(pth),
        sha256: None,
        kind: Kind::LightGlue,
    }
}

/// A fresh, empty folder under the system temp dir.
fn temp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lightglue-download-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cache(dir: &Path) -> Cache {
    let mut c = Cache::new(vec![dir.to_path_buf()]);
    c.download.progress = false;
    c.download.connect_timeout = Duration::from_secs(2);
    c.download.read_timeout = Duration::from_secs(2);
    c
}

fn files_in(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect()
}

/// Downloads from a server on 127.0.0.1 that answers well, badly, or not at all.
#[cfg(feature = "download")]
mod http {
    use super::*;
    use std::io::{Read, Write};
    use std::net::{TcpListener, TcpStream};
    use std::thread::JoinHandle;
    use std::time::Instant;

    /// How the test server answers.
    #[derive(Clone, Copy)]
    enum Reply {
        Good,
        /// Promise the full length, send half, close.
        Truncated,
        /// The right length, one byte flipped.
        Corrupt,
        /// Read the request, never answer (until the server stops).
        Silent,
    }

    /// Serves `body` to at most `requests` connections on 127.0.0.1, then stops; it also stops
    /// after 10 s whatever happened. Returns the URL and the thread (yielding the request count).
    fn serve(body: Vec<u8>, reply: Reply, requests: usize) -> (String, JoinHandle<usize>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let url = format!("http://{}/files/tiny.pth", listener.local_addr().unwrap());
        let thread = std::thread::spawn(move || {
            let deadline = Instant::now() + Duration::from_secs(10);
            let mut served = 0;
            while served < requests && Instant::now() < deadline {
                let mut stream = match listener.accept() {
                    Ok((s, _)) => s,
                    Err(_) => {
                        std::thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                };
                served += 1;
                stream.set_nonblocking(false).unwrap();
                stream
                    .set_read_timeout(Some(Duration::from_secs(5)))
                    .unwrap();
                read_request(&mut stream);
                let header = |len: usize| {
                    format!("HTTP/1.1 200 OK\r\nContent-Length: {len}\r\nConnection: close\r\n\r\n")
                };
                let _ = match reply {
                    Reply::Good => stream
                        .write_all(header(body.len()).as_bytes())
                        .and_then(|_| stream.write_all(&body)),
                    Reply::Truncated => stream
                        .write_all(header(body.len()).as_bytes())
                        .and_then(|_| stream.write_all(&body[..body.len() / 2])),
                    Reply::Corrupt => {
                        let mut bad = body.clone();
                        bad[body.len() / 2] ^= 1;
                        stream
                            .write_all(header(bad.len()).as_bytes())
                            .and_then(|_| stream.write_all(&bad))
                    }
                    Reply::Silent => {
                        // Hold the connection open until the client gives up (reads see EOF).
                        let _ = stream.read(&mut [0; 1]);
                        Ok(())
                    }
                };
            }
            served
        });
        (url, thread)
    }

    fn read_request(stream: &mut TcpStream) {
        let mut req = Vec::new();
        let mut byte = [0; 1];
        while !req.ends_with(b"\r\n\r\n") && stream.read(&mut byte).is_ok_and(|n| n == 1) {
            req.push(byte[0]);
        }
    }

    #[test]
    fn good_download_is_checked_converted_and_cached() {
        let pth = tiny_pth();
        let (url, server) = serve(pth.clone(), Reply::Good, 1);
        let dir = temp_dir("good");
        let cache = cache(&dir);
        let src = source(url, &pth);
        let path = cache.get(&src).unwrap();
        assert_eq!(path, dir.join("tiny.safetensors"));
        // Cached now: the server (one request only) is not asked again.
        assert_eq!(cache.get(&src).unwrap(), path);
        assert_eq!(server.join().unwrap(), 1);
        assert_eq!(
            files_in(&dir),
            ["tiny.safetensors"],
            "no temporary file left"
        );
        let f = TensorFile::open(&path).unwrap();
        assert_eq!(f.names().collect::<Vec<_>>(), ["posenc.Wr.weight"]);
        assert_eq!(
            f.f32("posenc.Wr.weight").unwrap().data,
            [1.0, 3.0, 2.0, 4.0]
        );
        assert_eq!(f.metadata("source"), Some("tiny.pth"));
        assert_eq!(f.metadata("source_sha256"), Some(&*hex(&pth)));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn truncated_download_is_an_error_and_leaves_no_entry() {
        let pth = tiny_pth();
        let (url, server) = serve(pth.clone(), Reply::Truncated, 1);
        let dir = temp_dir("truncated");
        let src = source(url.clone(), &pth);
        let e = cache(&dir).get(&src).unwrap_err();
        server.join().unwrap();
        let msg = e.to_string();
        assert!(
            matches!(&e, Error::WeightsUnavailable { source: Some(s), .. }
                if matches!(**s, Error::Download { .. })),
            "{e:?}"
        );
        assert!(
            msg.contains(&url) && msg.contains("tools/fetch_weights.sh"),
            "{msg}"
        );
        assert!(
            msg.contains("LIGHTGLUE_WEIGHTS_DIR") && msg.contains("`download`"),
            "{msg}"
        );
        assert!(files_in(&dir).is_empty(), "{:?}", files_in(&dir));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn corrupt_download_is_a_checksum_error_and_leaves_no_entry() {
        let pth = tiny_pth();
        let (url, server) = serve(pth.clone(), Reply::Corrupt, 1);
        let dir = temp_dir("corrupt");
        let src = source(url.clone(), &pth);
        let e = cache(&dir).fetch(&src).unwrap_err();
        server.join().unwrap();
        let Error::Checksum {
            file,
            expected,
            found,
            origin,
        } = &e
        else {
            panic!("{e:?}")
        };
        assert_eq!(
            (&**file, &**expected, &**origin),
            ("tiny.pth", &*hex(&pth), &*url)
        );
        assert_ne!(found, expected);
        let msg = e.to_string();
        assert!(
            msg.contains(expected) && msg.contains(found) && msg.contains(&url),
            "{msg}"
        );
        assert!(files_in(&dir).is_empty(), "{:?}", files_in(&dir));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn silent_server_times_out_quickly() {
        let pth = tiny_pth();
        let (url, server) = serve(pth.clone(), Reply::Silent, 1);
        let dir = temp_dir("silent");
        let mut cache = cache(&dir);
        cache.download.read_timeout = Duration::from_millis(300);
        let start = Instant::now();
        let e = cache.fetch(&source(url, &pth)).unwrap_err();
        let took = start.elapsed();
        assert!(took < Duration::from_secs(3), "took {took:?}");
        assert!(matches!(e, Error::Download { .. }), "{e:?}");
        assert!(e.to_string().to_lowercase().contains("timeout"), "{e}");
        server.join().unwrap();
        assert!(files_in(&dir).is_empty());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn refused_connection_fails_quickly() {
        // A port nobody listens on: bind one, then free it.
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let dir = temp_dir("refused");
        let url = format!("http://127.0.0.1:{port}/tiny.pth");
        let start = Instant::now();
        let e = cache(&dir).fetch(&source(url.clone(), b"")).unwrap_err();
        assert!(start.elapsed() < Duration::from_secs(3));
        assert!(
            matches!(e, Error::Download { .. }) && e.to_string().contains(&url),
            "{e}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[cfg(not(feature = "download"))]
#[test]
fn without_the_feature_the_error_says_how_to_get_the_weights() {
    let dir = temp_dir("nofeature");
    let e = cache(&dir)
        .get(&source("http://127.0.0.1:9/x.pth".into(), b""))
        .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("no cargo feature `download`"), "{msg}");
    assert!(msg.contains("tools/fetch_weights.sh") && msg.contains("LIGHTGLUE_WEIGHTS_DIR"));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn local_install_checks_the_sum() {
    let pth = tiny_pth();
    let dir = temp_dir("install");
    let file = dir.join("in.pth");
    std::fs::write(&file, &pth).unwrap();
    let cache = cache(&dir.join("cache"));
    let mut src = source(String::new(), &pth);
    let out = cache.install(&src, &file).unwrap();
    assert_eq!(cache.verify(&src).unwrap(), Some(out.clone()));
    src.sha256 = Some("00".repeat(32));
    assert!(matches!(cache.verify(&src), Err(Error::Checksum { .. })));
    src.pth_sha256 = "11".repeat(32);
    std::fs::remove_file(&out).unwrap();
    assert!(matches!(
        cache.install(&src, &file),
        Err(Error::Checksum { .. })
    ));
    assert!(files_in(&dir.join("cache")).is_empty());
    std::fs::remove_dir_all(dir).unwrap();
}

/// The real files, converted by this crate from the released checkpoints, have the sums of
/// `weights/README.md`. Needs the cache filled: this fails, on purpose, when it is not.
#[test]
fn cached_real_weights_have_the_published_sums() {
    let cache = Cache::from_env();
    for p in Pretrained::ALL {
        let path = match cache.verify(&p.source()) {
            Ok(Some(path)) => path,
            Ok(None) => panic!(
                "{} is not in the weights cache ({:?}): run `tools/fetch_weights.sh` (or \
                 `cargo run --release --features cli --bin lightglue -- weights fetch`), or set \
                 LIGHTGLUE_WEIGHTS_DIR to a folder holding it",
                p.cache_name(),
                cache.dirs
            ),
            Err(e) => panic!("{e}; delete it and run `tools/fetch_weights.sh`"),
        };
        let f = TensorFile::open(&path).unwrap();
        assert_eq!(f.metadata("source"), Some(p.pth_name()));
        assert_eq!(f.metadata("source_sha256"), Some(p.pth_sha256()));
        match p {
            Pretrained::DiskLightGlue | Pretrained::AlikedLightGlue => assert_eq!(
                Weights::from_tensors(&f).unwrap().parameter_count(),
                11_884_625
            ),
            Pretrained::DiskDepth => drop(DiskWeights::from_tensors(&f).unwrap()),
            Pretrained::AlikedT16
            | Pretrained::AlikedN16
            | Pretrained::AlikedN16Rot
            | Pretrained::AlikedN32 => assert_eq!(f.metadata("kind"), Some("aliked")),
        }
    }
}
