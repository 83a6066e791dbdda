//! The render bench end to end in its quick plan, into a temporary directory. Needs the real
//! phantoms and renderer (it panics on their stubs until they are merged).

use isomill::bench::plan::Plan;

fn data_rows(path: &std::path::Path) -> (String, usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let header = text.lines().next().unwrap_or_default().to_string();
    (header, text.lines().count().saturating_sub(1))
}

#[test]
fn quick_render_bench_writes_every_file() {
    let dir = tempfile::tempdir().unwrap();
    let plan = Plan::quick();
    let mut log = Vec::new();
    let (report, summary) = isomill::bench::render::run(&plan, dir.path(), &mut log).unwrap();

    let (header, rows) = data_rows(&dir.path().join("render.csv"));
    assert!(header.starts_with("phantom,noise,interpolant,search,tolerance,width,height,rays"));
    assert_eq!(rows, plan.runs().len());
    let (_, rows) = data_rows(&dir.path().join("misses.csv"));
    let m = &plan.misses;
    assert_eq!(
        rows,
        m.phantoms.len() * m.interpolants.len() * m.steps_mm.len()
    );
    let (_, rows) = data_rows(&dir.path().join("speed.csv"));
    assert_eq!(rows, plan.speed.interpolants.len());
    let (header, rows) = data_rows(&dir.path().join("views.csv"));
    assert!(header.starts_with("angle_deg,view,width,height,rays"));
    assert_eq!(rows, plan.views.angles_deg.len());
    assert!(dir.path().join("views.png").exists());

    let png = std::fs::read(dir.path().join("render.png")).unwrap();
    let info = png::Decoder::new(std::io::Cursor::new(png))
        .read_info()
        .unwrap()
        .info()
        .clone();
    assert!(info.width >= plan.panel.0 && info.height >= plan.panel.1);

    // Every accuracy render hit its phantom and was compared somewhere off the rim.
    for r in &report.renders {
        assert!(
            r.stats.hits > 0,
            "{} {} hit nothing",
            r.phantom,
            r.interpolant
        );
        assert!(r.errors.compared > 0, "{} {}", r.phantom, r.interpolant);
        assert!(r.errors.rms_mm.is_finite() && r.errors.rms_mm <= r.errors.max_mm);
    }
    // Every target gets a verdict line.
    for t in ["exact search", "M rays/s", "B-spline RMS", "oblique views"] {
        assert!(
            summary.lines().any(|l| l.contains(t)
                && (l.starts_with("PASS") || l.starts_with("FAIL") || l.starts_with("SKIP"))),
            "no verdict for `{t}` in\n{summary}"
        );
    }
    assert!(dir.path().join("summary.txt").exists());
    // The run says how long it took, on how many threads, and how busy the machine was.
    assert!(summary.contains("whole bench: wall "), "{summary}");
    assert!(summary.contains("load average"), "{summary}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("render.json")).unwrap())
            .unwrap();
    let clock = &json["clock"];
    assert!(clock["wall_seconds"].as_f64().unwrap() > 0.0);
    assert!(clock["threads"].as_u64().unwrap() >= 1);
    #[cfg(target_os = "linux")]
    {
        assert!(clock["cpu_seconds"].as_f64().unwrap() > 0.0);
        assert_eq!(clock["load_average_start"].as_array().unwrap().len(), 3);
    }
    assert_eq!(
        json["renders"].as_array().unwrap().len(),
        report.renders.len()
    );
    assert!(json["renders"][0]["wall_seconds"].as_f64().unwrap() > 0.0);
    assert!(json["busy"].is_boolean());
    assert!(!log.is_empty());
}
