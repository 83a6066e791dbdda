//! What a client may hand the daemon: every file a job reads stays inside `input_dirs` and is
//! copied at submit, every API field is checked, and volumes stay under the voxel cap.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use isomill::daemon::api::{Axis, Request};
use isomill::daemon::client::Client;
use isomill::daemon::config;
use isomill::daemon::job::Stage;
use isomill::daemon::link::{
    LinkError, MillCommand, MillLink, MillStatus, NoMill, Program, StreamEvent,
};
use isomill::volume::phantom::{build, PhantomKind, PhantomSpec};
use tokio::sync::{mpsc, watch};

use crate::common::{follow, ServedDaemon};

const TOOLS: &str =
    "[tools.ball3]\nshape = \"ball:3\"\nfeed_mm_min = 800\nplunge_mm_min = 200\nrpm = 12000\n";

fn settings(root: &Path, extra: &str) -> config::Settings {
    config::parse(
        &config_text(root, "", extra),
        Path::new("isomill.toml"),
        root,
    )
    .unwrap()
}

/// The test config with `storage` lines added to `[storage]` and `extra` tables at the end.
fn config_text(root: &Path, storage: &str, extra: &str) -> String {
    std::fs::create_dir_all(root.join("in")).unwrap();
    std::fs::create_dir_all(root.join("outside")).unwrap();
    format!(
        "[serial]\nport = \"/dev/null\"\n[machine]\ntravel_mm = [200, 200, 100]\nsafe_z_mm = 5\n\
         {TOOLS}[storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n{storage}[api]\nsocket = \"api.sock\"\n{extra}"
    )
}

/// A link that records every command and accepts every stream without answering.
struct Recorder {
    status: watch::Sender<MillStatus>,
    commands: Arc<Mutex<Vec<MillCommand>>>,
}

impl MillLink for Recorder {
    fn command(&self, cmd: MillCommand) -> Result<(), LinkError> {
        self.commands.lock().unwrap().push(cmd);
        Ok(())
    }
    fn status(&self) -> watch::Receiver<MillStatus> {
        self.status.subscribe()
    }
    fn start_stream(
        &self,
        _id: u64,
        _program: Program,
        _events: mpsc::Sender<StreamEvent>,
    ) -> Result<(), LinkError> {
        Err(LinkError::Refused("the recorder does not stream".into()))
    }
}

fn recorder() -> (Arc<Recorder>, Arc<Mutex<Vec<MillCommand>>>) {
    let (status, _) = watch::channel(MillStatus {
        connected: true,
        state: Some(isomill_protocol::MachineState::Idle),
        mpos: Some([0.0; 3]),
        feed_override: Some(100),
        last_problem: None,
    });
    let commands = Arc::new(Mutex::new(Vec::new()));
    (
        Arc::new(Recorder {
            status,
            commands: commands.clone(),
        }),
        commands,
    )
}

fn no_mill(root: &Path) -> ServedDaemon {
    ServedDaemon::start(settings(root, ""), || {
        Arc::new(NoMill::new("test: no mill"))
    })
}

fn submit_job(c: &mut Client, text: &str, base: &Path) -> Result<u64, String> {
    c.request(&Request::Submit {
        job_toml: Some(text.into()),
        gcode: None,
        base_dir: Some(base.to_path_buf()),
        name: None,
    })
    .map(|r| r["job"]["id"].as_u64().unwrap())
    .map_err(|e| e.to_string())
}

fn job_toml(volume: &str) -> String {
    format!(
        "name = \"sphere\"\nvolume = \"{volume}\"\ntool = \"ball3\"\n\
         [render]\niso = 0.0\npixel_mm = 0.5\nsize = [24, 24]\n\
         [placement]\nstock_mm = [12, 12, 4]\n[toolpath]\nstepover_mm = 1.0\n"
    )
}

fn sphere_volume() -> isomill::volume::Volume {
    build(&PhantomSpec {
        kind: PhantomKind::Sphere,
        spacing: [4.0; 3],
        noise_hu: 0.0,
        blur_mm: 0.0,
        seed: 1,
    })
    .volume
}

/// Writes `vol` as a raw detached NRRD pair: `header` naming `data_ref` as its data file,
/// the samples (float, little endian) at `data`.
fn write_nhdr(vol: &isomill::volume::Volume, header: &Path, data_ref: &str, data: &Path) {
    let [x, y, z] = vol.dims();
    let s = vol.spacing();
    let o = vol.origin();
    let text = format!(
        "NRRD0004\ntype: float\ndimension: 3\nsizes: {x} {y} {z}\nspacings: {} {} {}\n\
         space origin: ({},{},{})\nencoding: raw\nendian: little\ndata file: {data_ref}\n",
        s[0], s[1], s[2], o[0], o[1], o[2]
    );
    std::fs::write(header, text).unwrap();
    let bytes: Vec<u8> = vol.data().iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(data, bytes).unwrap();
}

#[test]
fn override_at_the_i32_limits_is_refused_without_touching_the_mill() {
    let dir = tempfile::tempdir().unwrap();
    let (link, commands) = recorder();
    let r = ServedDaemon::start(settings(dir.path(), ""), move || link);
    let mut c = r.client();
    for feed in [i32::MIN, i32::MIN + 1, i32::MAX, -101, 101, 0] {
        let e = c.request(&Request::Override { feed }).unwrap_err();
        assert!(e.to_string().contains("feed"), "{feed}: {e}");
        assert!(e.to_string().contains(&feed.to_string()), "{feed}: {e}");
    }
    assert!(commands.lock().unwrap().is_empty());
    for feed in [-100, -1, 1, 100] {
        c.request(&Request::Override { feed }).unwrap();
    }
    assert_eq!(commands.lock().unwrap().len(), 4);
    r.stop();
}

#[test]
fn api_names_with_control_characters_or_too_long_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let r = no_mill(dir.path());
    let mut c = r.client();
    let nc = dir.path().join("in/a.nc");
    std::fs::write(&nc, "G0 X-1\n").unwrap();
    let submit = |c: &mut Client, name: String| {
        c.request(&Request::Submit {
            job_toml: None,
            gcode: Some(nc.clone()),
            base_dir: None,
            name: Some(name),
        })
    };
    for bad in [
        "\u{1b}]0;pwned\u{7}\u{1b}[2J".to_string(),
        "a\nb".to_string(),
        "x".repeat(60_000),
        "é".repeat(201),
    ] {
        let e = submit(&mut c, bad).unwrap_err().to_string();
        assert!(e.contains("name"), "{e}");
        assert!(e.contains("200"), "{e}");
    }
    let e = c
        .request(&Request::Submit {
            job_toml: None,
            gcode: Some(PathBuf::from("in/\u{1b}[31ma.nc")),
            base_dir: Some(dir.path().to_path_buf()),
            name: None,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("gcode") && e.contains("control"), "{e}");
    // The same rule for a name given in a JOB.toml.
    let e = submit_job(
        &mut c,
        &format!("name = \"{}\"\n", "x".repeat(300)),
        dir.path(),
    )
    .unwrap_err();
    assert!(e.contains("name"), "{e}");
    // 200 characters (not bytes) is fine.
    let ok = submit(&mut c, "é".repeat(200)).unwrap();
    assert_eq!(ok["job"]["name"], "é".repeat(200));
    let jobs = c.request(&Request::Jobs).unwrap();
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 1);
    r.stop();
}

#[test]
fn a_detached_data_file_outside_the_input_dirs_is_refused_at_submit() {
    let dir = tempfile::tempdir().unwrap();
    let r = no_mill(dir.path());
    let mut c = r.client();
    let vol = sphere_volume();
    let inside = dir.path().join("in");
    let outside = dir.path().join("outside/secret.raw");
    // An absolute path out.
    write_nhdr(
        &vol,
        &inside.join("abs.nhdr"),
        outside.to_str().unwrap(),
        &outside,
    );
    let e = submit_job(&mut c, &job_toml("abs.nhdr"), &inside).unwrap_err();
    assert!(e.contains("outside the allowed input directories"), "{e}");
    assert!(e.contains("secret.raw"), "{e}");
    // A relative path out.
    write_nhdr(
        &vol,
        &inside.join("rel.nhdr"),
        "../outside/secret.raw",
        &outside,
    );
    let e = submit_job(&mut c, &job_toml("rel.nhdr"), &inside).unwrap_err();
    assert!(e.contains("outside the allowed input directories"), "{e}");
    // A data file inside that is a symlink out.
    std::os::unix::fs::symlink(&outside, inside.join("link.raw")).unwrap();
    write_nhdr(
        &vol,
        &inside.join("ln.nhdr"),
        "link.raw",
        &inside.join("unused.raw"),
    );
    let e = submit_job(&mut c, &job_toml("ln.nhdr"), &inside).unwrap_err();
    assert!(e.contains("outside the allowed input directories"), "{e}");
    // A MetaImage whose ElementDataFile leads out.
    std::fs::write(
        inside.join("out.mhd"),
        format!(
            "ObjectType = Image\nNDims = 3\nDimSize = 1 1 1\nElementType = MET_FLOAT\n\
             ElementDataFile = {}\n",
            outside.display()
        ),
    )
    .unwrap();
    let e = submit_job(&mut c, &job_toml("out.mhd"), &inside).unwrap_err();
    assert!(e.contains("outside the allowed input directories"), "{e}");
    // Nothing was queued.
    let jobs = c.request(&Request::Jobs).unwrap();
    assert_eq!(jobs["jobs"], serde_json::json!([]));
    // The same detached pair entirely inside is fine.
    write_nhdr(
        &vol,
        &inside.join("ok.nhdr"),
        "ok.raw",
        &inside.join("ok.raw"),
    );
    submit_job(&mut c, &job_toml("ok.nhdr"), &inside).unwrap();
    r.stop();
}

#[test]
fn a_render_job_over_the_voxel_cap_is_refused_at_submit_naming_the_size() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let text = config_text(root, "max_voxels = 1000\n", "");
    let s = config::parse(&text, Path::new("isomill.toml"), root).unwrap();
    assert_eq!(s.storage.max_voxels, 1000);
    let r = ServedDaemon::start(s, || Arc::new(NoMill::new("test: no mill")));
    let mut c = r.client();
    let vol = sphere_volume();
    isomill::volume::io::save(&root.join("in/sphere.nrrd"), &vol).unwrap();
    let e = submit_job(&mut c, &job_toml("sphere.nrrd"), &root.join("in")).unwrap_err();
    let [x, y, z] = vol.dims();
    assert!(
        e.contains("sphere.nrrd") && e.contains("cap of 1000 voxels"),
        "{e}"
    );
    assert!(e.contains(&format!("{} voxels", x * y * z)), "{e}");
    assert_eq!(
        c.request(&Request::Jobs).unwrap()["jobs"],
        serde_json::json!([])
    );
    // Nothing staged is left behind.
    let left: Vec<_> = std::fs::read_dir(root.join("data/jobs"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "{left:?}");
    r.stop();
}

#[test]
fn the_new_settings_are_range_checked_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let tcp =
        |extra: &str| format!("[api.tcp]\nlisten = \"127.0.0.1:0\"\ntoken = \"{TOKEN}\"\n{extra}");
    for (storage, extra, field) in [
        ("max_voxels = 0\n", String::new(), "storage.max_voxels"),
        ("", tcp("max_connections = 0\n"), "api.tcp.max_connections"),
        ("", tcp("auth_timeout_ms = 1\n"), "api.tcp.auth_timeout_ms"),
    ] {
        let text = config_text(root, storage, &extra);
        let e = config::parse(&text, Path::new("isomill.toml"), root).unwrap_err();
        assert_eq!(e.field(), Some(field), "{e}");
    }
    let s = settings(root, &tcp(""));
    let t = s.api.tcp.unwrap();
    assert_eq!((t.auth_timeout.as_millis(), t.max_connections), (5000, 64));
    assert!(s.storage.max_voxels >= 1);
}

/// A daemon without a mill whose queue a failed G-code job has stopped, so later jobs wait;
/// with a client and a subscribed one.
fn stopped_queue(root: &Path) -> (ServedDaemon, Client, Client) {
    let r = no_mill(root);
    let mut c = r.client();
    let mut sub = r.client();
    sub.request(&Request::Subscribe).unwrap();
    let nc = root.join("in/stop.nc");
    std::fs::write(&nc, "G0 X-1\n").unwrap();
    let id = crate::common::submit_gcode(&mut c, nc);
    let (_, end) = follow(&mut sub, id);
    assert_eq!(end.stage, Stage::Failed);
    (r, c, sub)
}

#[test]
fn swapping_a_queued_jobs_volume_for_a_link_out_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (r, mut c, mut sub) = stopped_queue(root);

    let inside = root.join("in");
    isomill::volume::io::save(&inside.join("sphere.nrrd"), &sphere_volume()).unwrap();
    let id = submit_job(&mut c, &job_toml("sphere.nrrd"), &inside).unwrap();
    // While it waits, the volume becomes a link to a file outside that is not even a volume.
    let outside = root.join("outside/other.nrrd");
    std::fs::write(&outside, b"NRRD0004\nthis is the outside file\n").unwrap();
    std::fs::remove_file(inside.join("sphere.nrrd")).unwrap();
    std::os::unix::fs::symlink(&outside, inside.join("sphere.nrrd")).unwrap();

    c.request(&Request::ResumeQueue).unwrap();
    let (stages, end) = follow(&mut sub, id);
    // It rendered and planned from its own copy; only the missing mill stopped it.
    assert!(stages.contains(&Stage::Planning), "{stages:?} {end:?}");
    assert!(stages.contains(&Stage::Checking), "{stages:?} {end:?}");
    let reason = end.reason.map(|r| r.to_string()).unwrap_or_default();
    assert!(!reason.contains("other.nrrd"), "{reason}");
    assert!(reason.contains("no mill connected"), "{reason}");
    r.stop();
}

#[test]
fn a_dicom_series_folder_is_a_render_job_input() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (r, mut c, mut sub) = stopped_queue(root);

    let series = root.join("in/series");
    std::fs::create_dir_all(&series).unwrap();
    let spec = crate::clinical::SeriesSpec::axial("1.2.826.0.1.3680043.10.9.1", 6);
    let files = crate::clinical::write_series(&spec, &series, 3);
    let text = job_toml("series").replace("pixel_mm = 0.5", "pixel_mm = 0.4");
    let id = submit_job(&mut c, &text, &root.join("in")).unwrap();
    // The series is copied at submit: removing a slice afterwards changes nothing.
    std::fs::remove_file(&files[2]).unwrap();
    c.request(&Request::ResumeQueue).unwrap();
    let (stages, end) = follow(&mut sub, id);
    assert!(stages.contains(&Stage::Planning), "{stages:?} {end:?}");

    // A slice that is a link out makes the whole series refused, naming it.
    let other = root.join("outside/slice");
    std::fs::copy(&files[0], &other).unwrap();
    std::os::unix::fs::symlink(&other, series.join("IM9999")).unwrap();
    let e = submit_job(&mut c, &text, &root.join("in")).unwrap_err();
    assert!(e.contains("outside the allowed input directories"), "{e}");
    assert!(e.contains("IM9999"), "{e}");
    r.stop();
}

const TOKEN: &str = "test-token-0123456789";

fn tcp_settings(root: &Path, auth_ms: u64, max: usize) -> config::Settings {
    settings(
        root,
        &format!(
            "[api.tcp]\nlisten = \"127.0.0.1:0\"\ntoken = \"{TOKEN}\"\n\
             auth_timeout_ms = {auth_ms}\nmax_connections = {max}\n"
        ),
    )
}

/// Reads what the daemon sends until it closes; `None` if it did not close within the
/// safety timeout (so a regression fails instead of hanging the suite).
fn read_until_closed(s: &mut std::net::TcpStream) -> Option<String> {
    use std::io::Read;
    s.set_read_timeout(Some(std::time::Duration::from_secs(60)))
        .unwrap();
    let mut got = Vec::new();
    match s.read_to_end(&mut got) {
        Ok(_) => Some(String::from_utf8_lossy(&got).into_owned()),
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => {
            Some(String::from_utf8_lossy(&got).into_owned())
        }
        Err(_) => None,
    }
}

#[test]
fn idle_unauthenticated_tcp_clients_are_closed_after_the_deadline() {
    let dir = tempfile::tempdir().unwrap();
    let r = ServedDaemon::start(tcp_settings(dir.path(), 200, 64), || {
        Arc::new(NoMill::new("test: no mill"))
    });
    let addr = r.tcp.unwrap();
    let mut idle = std::net::TcpStream::connect(addr).unwrap();
    let said = read_until_closed(&mut idle).expect("the idle client was never closed");
    assert!(said.contains("token"), "{said}");
    // A client that authenticates in time is served.
    let mut c = Client::tcp(&addr.to_string(), TOKEN.into()).unwrap();
    assert_eq!(c.request(&Request::Status).unwrap()["ok"], true);
    r.stop();
}

#[test]
fn tcp_clients_beyond_the_cap_are_refused_while_the_unix_socket_answers() {
    let dir = tempfile::tempdir().unwrap();
    let r = ServedDaemon::start(tcp_settings(dir.path(), 600_000, 4), || {
        Arc::new(NoMill::new("test: no mill"))
    });
    let addr = r.tcp.unwrap();
    let mut unix = r.client();
    let idle: Vec<std::net::TcpStream> = (0..4)
        .map(|_| std::net::TcpStream::connect(addr).unwrap())
        .collect();
    // Each of the four is counted before the next connects: the status answers between.
    assert_eq!(unix.request(&Request::Status).unwrap()["ok"], true);
    let mut extra = std::net::TcpStream::connect(addr).unwrap();
    let said = read_until_closed(&mut extra).expect("the fifth client was kept open");
    assert!(said.contains("too many connections"), "{said}");
    assert_eq!(unix.request(&Request::Status).unwrap()["ok"], true);
    // A slot freed is a slot usable.
    drop(idle);
    let mut served = None;
    for _ in 0..500 {
        let mut c = Client::tcp(&addr.to_string(), TOKEN.into()).unwrap();
        if let Ok(v) = c.request(&Request::Status) {
            served = Some(v);
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert_eq!(served.expect("no slot came free")["ok"], true);
    r.stop();
}

#[test]
fn cli_output_into_a_closed_pipe_ends_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let r = no_mill(dir.path());
    let mut c = r.client();
    let nc = dir.path().join("in/a.nc");
    std::fs::write(&nc, "G0 X-1\n").unwrap();
    for _ in 0..3 {
        crate::common::submit_gcode(&mut c, nc.clone());
    }
    for args in [&["jobs"][..], &["status"][..], &["jobs", "--json"][..]] {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_isomill"))
            .args(args)
            .arg("--socket")
            .arg(&r.socket)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // The reader goes away before anything is written: every write meets EPIPE.
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_ne!(out.status.code(), Some(101), "{args:?}: {err}");
        assert!(out.status.success(), "{args:?}: {:?} {err}", out.status);
    }
    r.stop();
}

mod fuzz {
    use super::*;
    use isomill::daemon::client::ClientError;
    use proptest::prelude::*;

    fn text() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<String>(),
            "[a-z ]{0,20}",
            "\\PC{190,260}",
            Just("\u{1b}[2J\u{1b}]0;x\u{7}".to_string()),
            Just("x".repeat(60_000)),
        ]
    }

    fn path(root: PathBuf) -> impl Strategy<Value = PathBuf> {
        prop_oneof![
            any::<String>().prop_map(PathBuf::from),
            Just(root.join("in/a.nc")),
            Just(PathBuf::from("in/a.nc")),
            Just(PathBuf::from("/etc/passwd")),
            Just(root.join("in/\u{1b}[31ma.nc")),
        ]
    }

    fn request(root: PathBuf) -> impl Strategy<Value = Request> {
        let submit = (
            proptest::option::of(prop_oneof![
                text(),
                Just("gcode = \"a.nc\"\n".to_string()),
                Just("volume = \"a.nc\"\ntool = \"ball3\"\n".to_string()),
            ]),
            proptest::option::of(path(root.clone())),
            proptest::option::of(prop_oneof![
                Just(root.join("in")),
                any::<String>().prop_map(PathBuf::from)
            ]),
            proptest::option::of(text()),
        )
            .prop_map(|(job_toml, gcode, base_dir, name)| Request::Submit {
                job_toml,
                gcode,
                base_dir,
                name,
            });
        prop_oneof![
            submit,
            prop_oneof![any::<i32>(), Just(i32::MIN), Just(i32::MAX), -101..=101i32]
                .prop_map(|feed| Request::Override { feed }),
            (any::<u64>(), any::<Option<u64>>(), any::<bool>()).prop_map(
                |(id, from_line, position_confirmed)| Request::ResumeJob {
                    id,
                    from_line,
                    position_confirmed,
                }
            ),
            Just(Request::Home),
            proptest::collection::vec(
                prop_oneof![Just(Axis::X), Just(Axis::Y), Just(Axis::Z)],
                0..6
            )
            .prop_map(|axes| Request::Zero { axes }),
            Just(Request::Status),
            Just(Request::Jobs),
            Just(Request::Hold),
            Just(Request::Resume),
            Just(Request::Abort),
            Just(Request::Unlock),
            Just(Request::ResumeQueue),
            Just(Request::Clear),
        ]
    }

    /// Every request is answered (the connection survives), a refusal says why, and what
    /// reaches the mill is bounded: at most one command per request, overrides in range.
    #[test]
    fn every_api_field_is_refused_clearly_or_handled_within_bounds() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let (link, commands) = recorder();
        let r = ServedDaemon::start(settings(&root, ""), move || link);
        std::fs::write(root.join("in/a.nc"), "G0 X-1\n").unwrap();
        let c = Mutex::new(r.client());
        let config = ProptestConfig {
            cases: 96,
            failure_persistence: None,
            ..ProptestConfig::default()
        };
        let mut runner = proptest::test_runner::TestRunner::new(config);
        let result = runner.run(&request(root.clone()), |req| {
            let before = commands.lock().unwrap().len();
            let reply = c.lock().unwrap().request(&req);
            match reply {
                Ok(v) => prop_assert_eq!(&v["ok"], true),
                Err(ClientError::Refused(m)) => prop_assert!(!m.trim().is_empty()),
                Err(e) => return Err(TestCaseError::fail(format!("{req:?}: {e}"))),
            }
            let cmds = commands.lock().unwrap();
            prop_assert!(cmds.len() <= before + 1, "{:?}", &cmds[before..]);
            for cmd in &cmds[before..] {
                if let MillCommand::FeedOverride(f) = cmd {
                    prop_assert!((1..=100).contains(&f.unsigned_abs()), "{req:?}");
                }
            }
            Ok(())
        });
        if let Err(e) = result {
            panic!("{e}");
        }
        // Whatever was stored can be listed, with names inside the rule.
        let jobs = c.lock().unwrap().request(&Request::Jobs).unwrap();
        for j in jobs["jobs"].as_array().unwrap() {
            let name = j["name"].as_str().unwrap();
            assert!(name.chars().count() <= 200, "{name:?}");
            assert!(!name.chars().any(char::is_control), "{name:?}");
        }
        r.stop();
    }
}
