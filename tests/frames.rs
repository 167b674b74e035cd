//! Camera frames from image files: values, layout, sizes, and the errors for bad files.

mod common;

use mmgcn::io::frames::{load_frames, select_frames};
use mmgcn::layout::Layout;

fn write_png(path: &std::path::Path, w: u32, h: u32, seed: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            ((x * 7 + y * 3 + seed) % 256) as u8,
            ((x * 11 + seed * 5) % 256) as u8,
            ((y * 13 + seed) % 256) as u8,
        ])
    });
    img.save(path).unwrap();
}

#[test]
fn png_frames_load_as_rgb_planes_in_unit_range() {
    let d = common::scratch_dir("png");
    let paths: Vec<_> = (0..3).map(|i| d.join(format!("f{i}.png"))).collect();
    for (i, p) in paths.iter().enumerate() {
        write_png(p, 13, 7, i as u32 * 40);
    }
    let t = load_frames(&paths, None).unwrap();
    assert_eq!(t.shape(), &[1, 3, 3, 7, 13]);
    // Channel 1 (green) of frame 2 at row 4, column 9.
    let (c, f, y, x) = (1usize, 2usize, 4usize, 9usize);
    let want = ((x as u32 * 11 + 80 * 5) % 256) as f32 / 255.0;
    assert_eq!(t.data()[((c * 3 + f) * 7 + y) * 13 + x], want);
    assert!(t.data().iter().all(|v| (0.0..=1.0).contains(v)));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn mixed_sizes_are_refused_unless_resized() {
    let d = common::scratch_dir("mixed");
    let (a, b) = (d.join("a.png"), d.join("b.jpg"));
    write_png(&a, 16, 12, 1);
    image::RgbImage::from_pixel(20, 10, image::Rgb([200, 100, 50]))
        .save(&b)
        .unwrap();
    let e = load_frames(&[&a, &b], None).unwrap_err().to_string();
    assert!(
        e.contains("b.jpg") && e.contains("20x10") && e.contains("16x12"),
        "{e}"
    );
    let t = load_frames(&[&a, &b], Some((12, 16))).unwrap();
    assert_eq!(t.shape(), &[1, 3, 2, 12, 16]);
    // A flat JPEG stays flat through the resize (within JPEG's rounding).
    let red_b: Vec<f32> = t.data()[192..384].to_vec();
    assert!(
        red_b.iter().all(|v| (v - 200.0 / 255.0).abs() < 0.03),
        "{:?}",
        &red_b[..4]
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn missing_and_broken_files_are_named() {
    let d = common::scratch_dir("bad");
    let missing = d.join("nope.png");
    let e = load_frames(&[&missing], None).unwrap_err().to_string();
    assert!(e.contains("nope.png"), "{e}");
    let broken = d.join("broken.png");
    std::fs::write(&broken, b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let e = load_frames(&[&broken], None).unwrap_err().to_string();
    assert!(e.contains("broken.png") && e.contains("PNG or JPEG"), "{e}");
    let none: [&std::path::Path; 0] = [];
    assert!(load_frames(&none, None).is_err());
    let all = [Some("a"), Some("b")];
    assert!(
        select_frames(&all, 0, 10).is_err(),
        "T = 10 samples no frame"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn color_path_entries_are_paths_or_null_and_nothing_else() {
    let d = common::scratch_dir("color-path");
    let nodes = serde_json::json!(vec![vec![[1.0, 2.0, 3.0, 1.0]; 26]; 3]);
    let write = |name: &str, color_path: serde_json::Value| {
        let p = d.join(name);
        let doc = serde_json::json!({"nodes": nodes, "label": [0, 0, 0], "color_path": color_path});
        std::fs::write(&p, doc.to_string()).unwrap();
        p
    };
    let ok = write("ok.json", serde_json::json!([null, "img/f1.png", null]));
    let seq = mmgcn::io::sequences::read_json(&ok, &Layout::bimacs()).unwrap();
    assert_eq!(
        seq.frame_files,
        vec![None, Some(d.join("img/f1.png")), None],
        "relative to the JSON's folder"
    );
    for (bad, says) in [
        (serde_json::json!([null, 5, null]), "entry 1 is 5"),
        (serde_json::json!(["", null, null]), "entry 0 is \"\""),
    ] {
        let p = write("bad.json", bad);
        let e = mmgcn::io::sequences::read_json(&p, &Layout::bimacs())
            .unwrap_err()
            .to_string();
        assert!(e.contains(says) && e.contains("bad.json"), "{e}");
    }
    std::fs::remove_dir_all(&d).ok();
}
