//! The job's span: what the runner logs about a job carries the job's id.

use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex};

use super::*;
use crate::daemon::config;
use crate::daemon::link::NoMill;

/// A log sink the test reads back.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn settings(root: &Path) -> config::Settings {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let text = "[serial]\nport = \"/dev/null\"\n[machine]\ntravel_mm = [200, 200, 100]\n\
                safe_z_mm = 5\n[storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n\
                [api]\nsocket = \"api.sock\"\n[timing]\nlink_wait_ms = 50\n";
    config::parse(text, Path::new("isomill.toml"), root).unwrap()
}

#[tokio::test(flavor = "current_thread")]
async fn a_jobs_log_lines_carry_its_id() {
    let log = Captured::default();
    let sink = log.clone();
    let subscriber = tracing_subscriber::fmt()
        .json()
        .with_max_level(tracing::Level::INFO)
        .with_writer(move || sink.clone())
        .finish();
    let _guard = tracing::subscriber::set_default(subscriber);

    let root = tempfile::tempdir().unwrap();
    let s = settings(root.path());
    let nc = root.path().join("in/a.nc");
    std::fs::write(&nc, "G0 X1\n").unwrap();
    let (d, _) = Daemon::open(s, Arc::new(NoMill::new("no port in this test")))
        .await
        .unwrap();
    let (_tx, mut shutdown) = watch::channel(false);
    let mut ids = Vec::new();
    for name in ["first", "second"] {
        let path = nc.clone();
        let rec = d
            .with_store(move |st| st.submit(name.into(), JobSource::Gcode { path }, None, 0))
            .await
            .unwrap();
        run_job(&d, rec.id, &mut shutdown).await;
        ids.push(rec.id);
    }

    let text = String::from_utf8(log.0.lock().unwrap().clone()).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for id in ids {
        let about: Vec<&serde_json::Value> = lines
            .iter()
            .filter(|l| {
                l["fields"]["message"]
                    .as_str()
                    .is_some_and(|m| m.starts_with(&format!("job {id} ")))
            })
            .collect();
        assert!(!about.is_empty(), "no line about job {id} in:\n{text}");
        for l in &about {
            assert_eq!(l["span"]["name"], "job", "{l}");
            assert_eq!(l["span"]["job"], id, "{l}");
        }
        // The wait for the link is logged by code that names no job: the span says whose.
        let waits = lines
            .iter()
            .filter(|l| {
                l["fields"]["message"]
                    .as_str()
                    .is_some_and(|m| m.starts_with("waiting up to"))
                    && l["span"]["job"] == id
            })
            .count();
        assert_eq!(waits, 1, "job {id}:\n{text}");
    }
}
