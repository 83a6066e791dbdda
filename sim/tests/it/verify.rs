//! `verify`: a cut against a target height field, end to end through EXR files.

use isomill_sim::app;
use isomill_sim::stock::{HeightField, StockBox};

#[test]
fn verify_reports_gouge_excess_and_writes_png() {
    let dir = tempfile::tempdir().unwrap();
    let b: StockBox = "0,0,-5:10,10,0".parse().unwrap();
    let mut cut = HeightField::from_stock(&b, 0.1);
    let mut target = cut.clone();
    // Target: a flat floor at −1. Cut: −1 everywhere except a 1×1 mm gouge of 0.2 mm at
    // the top-left corner and a 2×10 mm band 0.3 mm too high along the right edge.
    target.heights.iter_mut().for_each(|h| *h = -1.0);
    for row in 0..cut.ny {
        for col in 0..cut.nx {
            let (x, y) = cut.cell_center(col, row);
            let i = row * cut.nx + col;
            cut.heights[i] = if x < 1.0 && y > 9.0 {
                -1.2
            } else if x > 8.0 {
                -0.7
            } else {
                -1.0
            };
        }
    }
    let (cp, tp, png) = (
        dir.path().join("cut.exr"),
        dir.path().join("target.exr"),
        dir.path().join("dev.png"),
    );
    cut.write_exr(&cp).unwrap();
    target.write_exr(&tp).unwrap();
    let json = app::verify(&cp, &tp, 0.05, Some(&png), true, None).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let f = |k: &str| v[k].as_f64().unwrap();
    assert!((f("max_gouge") - 0.2).abs() < 1e-5, "{json}");
    assert!((f("excess_max") - 0.3).abs() < 1e-5, "{json}");
    assert!((f("excess_p95") - 0.3).abs() < 1e-5, "{json}");
    assert!((f("excess_mean") - 0.3 * 0.2).abs() < 1e-5, "{json}");
    assert!((f("area_out_of_tolerance") - 21.0).abs() < 1e-6, "{json}");
    assert!((f("area_gouged") - 1.0).abs() < 1e-6, "{json}");
    let at = v["max_gouge_at"].as_array().unwrap();
    assert!(at[0].as_f64().unwrap() < 1.0 && at[1].as_f64().unwrap() > 9.0);
    // The PNG: image plus colour bar, RGB; the gouge corner is blue, the band red.
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (100 + 24, 100));
    let px = |c: usize, row: usize| {
        let i = (row * info.width as usize + c) * 3;
        [buf[i], buf[i + 1], buf[i + 2]]
    };
    assert_eq!(px(0, 0)[2], 255);
    assert!(px(0, 0)[0] < 100);
    assert_eq!(px(95, 50)[0], 255);
    assert!(px(95, 50)[2] < 100);
    assert_eq!(px(50, 50), [255, 255, 255]);
    // Bad input is a typed error naming the file.
    let e = app::verify(&dir.path().join("nope.exr"), &tp, 0.05, None, false, None).unwrap_err();
    assert!(e.to_string().contains("nope.exr"), "{e}");
}
