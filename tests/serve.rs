//! `plan serve` on loopback: 200 requests, 4 at a time, over a PNG and a JPEG of the
//! sample, two gen-soles photos, a photo `plan` refuses and a body that is no image; every
//! answer is the CLI's (its plan less the timings, or its one-line error with a 4xx), an
//! oversized body gets a 413, the service serves on, and SIGTERM lets the request in
//! flight finish.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use synth::soles::{GenSoles, canonical_soles, render_scene};

fn plan() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_plan"));
    c.env_remove("RUST_LOG");
    c
}

/// What the CLI answers for a photo: its plan less the timings, or its error line.
#[derive(Debug, Clone, PartialEq)]
enum Answer {
    Plan(serde_json::Value),
    Error(String),
}

fn cli_answer(photo: &Path, dir: &Path) -> Answer {
    let out = dir.join("cli.json");
    let o = plan().arg("--image").arg(photo).arg("--out").arg(&out).arg("-q").output().unwrap();
    if o.status.success() {
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("timings_ms");
        Answer::Plan(v)
    } else {
        let err = String::from_utf8_lossy(&o.stderr);
        Answer::Error(err.trim_end().strip_prefix("error: ").unwrap().to_owned())
    }
}

/// One HTTP/1.1 request on a fresh connection: the status and the body.
fn request(addr: &str, method: &str, path: &str, body: &[u8]) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/octet-stream\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    // A body over the limit may be answered before it is all sent.
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("a header");
    let status = std::str::from_utf8(&raw[9..12]).unwrap().parse().unwrap();
    let head = String::from_utf8_lossy(&raw[..split]).to_lowercase();
    let mut body = raw[split + 4..].to_vec();
    if head.contains("transfer-encoding: chunked") {
        body = unchunk(&body);
    }
    (status, body)
}

fn unchunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n").unwrap();
        let n = usize::from_str_radix(std::str::from_utf8(&b[..eol]).unwrap().trim(), 16).unwrap();
        if n == 0 {
            return out;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + n]);
        b = &b[eol + 4 + n..];
    }
}

fn server_answer(addr: &str, photo: &Path, bytes: &[u8]) -> Answer {
    let (status, body) = request(addr, "POST", &format!("/plan?name={}", photo.display()), bytes);
    let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
    if status == 200 {
        let mut v = v;
        v.as_object_mut().unwrap().remove("timings_ms");
        Answer::Plan(v)
    } else {
        assert!((400..500).contains(&status), "{status}: {v}");
        Answer::Error(v["error"].as_str().unwrap().to_owned())
    }
}

/// `plan serve --listen 127.0.0.1:0 ARGS` and the address it says it listens on.
fn start(args: &[&str]) -> (Child, String) {
    let mut child =
        plan().args(["serve", "--listen", "127.0.0.1:0"]).args(args).stderr(Stdio::piped()).spawn().unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    let addr = first.split("http://").nth(1).unwrap().split_whitespace().next().unwrap().to_owned();
    // Drain the rest so the service never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, addr)
}

fn photos(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let sample = root.join("datasets/samples/sole/scene.png");
    let mut out = vec![(sample.clone(), std::fs::read(&sample).unwrap())];
    let jpg = dir.join("scene.jpg");
    image::open(&sample).unwrap().to_rgb8().save(&jpg).unwrap();
    out.push((jpg.clone(), std::fs::read(&jpg).unwrap()));
    let cfg = GenSoles { n: 1000, seed: 100, camera: geom::Camera::default(), world: Default::default() };
    for scene in [903, 935] {
        let s = render_scene(&cfg, &canonical_soles(), scene);
        let p = dir.join(format!("scene-{scene}.png"));
        formats::image::write_png(&p, 640, 480, formats::image::Channels::Rgb, &s.images[0].rgb).unwrap();
        out.push((p.clone(), std::fs::read(&p).unwrap()));
    }
    // A blank plane: no sole, refused.
    let blank = dir.join("blank.png");
    formats::image::write_png(&blank, 640, 480, formats::image::Channels::Rgb, &vec![128; 640 * 480 * 3]).unwrap();
    out.push((blank.clone(), std::fs::read(&blank).unwrap()));
    let junk = dir.join("junk.png");
    std::fs::write(&junk, b"not a photo").unwrap();
    out.push((junk.clone(), std::fs::read(&junk).unwrap()));
    out
}

#[test]
fn the_service_answers_as_the_cli_under_load_and_stops_gracefully() {
    let dir = tempfile::tempdir().unwrap();
    let photos = photos(dir.path());
    let expected: Vec<Answer> = photos.iter().map(|(p, _)| cli_answer(p, dir.path())).collect();
    assert!(matches!(expected[0], Answer::Plan(_)) && matches!(expected[2], Answer::Plan(_)), "{expected:?}");
    assert!(matches!(expected[4], Answer::Error(_)) && matches!(expected[5], Answer::Error(_)), "{expected:?}");
    let (mut child, addr) = start(&["--max-body", "2000000", "-q"]);
    let (status, body) = request(&addr, "GET", "/health", b"");
    assert_eq!(status, 200);
    assert_eq!(serde_json::from_slice::<serde_json::Value>(&body).unwrap()["status"], "ok");
    // 200 requests, 4 at a time, every photo in turn.
    let photos = std::sync::Arc::new(photos);
    let expected = std::sync::Arc::new(expected);
    let workers: Vec<_> = (0..4)
        .map(|t| {
            let (photos, expected, addr) = (photos.clone(), expected.clone(), addr.clone());
            std::thread::spawn(move || {
                for i in 0..50 {
                    let k = (t * 50 + i) % photos.len();
                    let got = server_answer(&addr, &photos[k].0, &photos[k].1);
                    assert_eq!(got, expected[k], "request {i} of worker {t}: {}", photos[k].0.display());
                }
            })
        })
        .collect();
    for w in workers {
        w.join().unwrap();
    }
    // Over --max-body: a 413 with the error as JSON, and the service goes on.
    let (status, body) = request(&addr, "POST", "/plan", &vec![0u8; 2_500_000]);
    assert_eq!(status, 413);
    let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(v["error"].as_str().unwrap().contains("over 2000000 bytes (plan serve --max-body)"), "{v}");
    let (status, _) = request(&addr, "POST", "/plan?format=csv", &photos[0].1);
    assert_eq!(status, 200);
    let (status, body) = request(&addr, "POST", "/plan?formt=csv", &photos[0].1);
    assert_eq!(status, 400, "{}", String::from_utf8_lossy(&body));
    // SIGTERM with a request in flight: it is answered, then the service exits cleanly.
    let in_flight = {
        let (addr, bytes) = (addr.clone(), photos[2].1.clone());
        std::thread::spawn(move || request(&addr, "POST", "/plan", &bytes))
    };
    std::thread::sleep(std::time::Duration::from_millis(30));
    let kill = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    assert_eq!(in_flight.join().unwrap().0, 200);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
}

/// A camera on the flange: each request's `?flange_pose=` places it, as `plan
/// --flange-pose` does; without one the request is refused; `?format=` is `--format`.
#[test]
fn each_request_is_planned_at_its_flange_pose_and_in_its_format() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let sample = root.join("datasets/samples/sole/scene.png");
    let bytes = std::fs::read(&sample).unwrap();
    // The sample camera 300 mm ahead of a flange: T_flange_cam with the sample's rotation.
    let mut cam: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("datasets/samples/sole/camera.json")).unwrap()).unwrap();
    let t = cam.as_object_mut().unwrap().remove("T_base_cam").unwrap();
    let mut t_fc = t.clone();
    t_fc[0][3] = serde_json::json!(300.0);
    t_fc[2][3] = serde_json::json!(0.0);
    cam["T_flange_cam"] = t_fc;
    let camera = dir.path().join("camera.json");
    std::fs::write(&camera, cam.to_string()).unwrap();
    let cam_arg = camera.to_str().unwrap();
    let poses = [[150.0, 0.0, 400.0], [150.0, 80.0, 420.0]];
    let (mut child, addr) = start(&["--camera", cam_arg, "-q"]);
    let (status, body) = request(&addr, "POST", "/plan", &bytes);
    assert_eq!(status, 400);
    assert!(String::from_utf8_lossy(&body).contains("give the flange's pose, ?flange_pose="));
    let mut answers = Vec::new();
    for (i, [x, y, z]) in poses.iter().enumerate() {
        let pose = dir.path().join(format!("flange{i}.json"));
        std::fs::write(&pose, format!("{{\"T\": [[1,0,0,{x}],[0,1,0,{y}],[0,0,1,{z}],[0,0,0,1]]}}")).unwrap();
        let out = dir.path().join("cli.csv");
        let o = plan()
            .arg("--image")
            .arg(&sample)
            .args(["--camera", cam_arg, "--format", "csv", "-q", "--flange-pose"])
            .arg(&pose)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let q = format!("/plan?format=csv&flange_pose=1,0,0,{x},0,1,0,{y},0,0,1,{z},0,0,0,1");
        let (status, body) = request(&addr, "POST", &q, &bytes);
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
        assert_eq!(String::from_utf8(body).unwrap(), std::fs::read_to_string(&out).unwrap(), "flange pose {i}");
        answers.push(std::fs::read_to_string(&out).unwrap());
    }
    assert_ne!(answers[0], answers[1], "the flange pose moves the waypoints");
    child.kill().unwrap();
    let _ = child.wait();
}
