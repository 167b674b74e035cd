//! The weight loader's errors: every problem of a checkpoint listed by name, malformed files
//! refused with a clear message, never a panic or a silently zero weight.

mod common;

use std::collections::BTreeMap;

use mmgcn::backend::Reference;
use mmgcn::io::safetensors::{StoredDtype, WeightFile, WeightProblem};
use mmgcn::layout::Layout;
use mmgcn::model::{ModelKind, MotionEncoder};
use mmgcn::{Error, HostTensor};
use safetensors::Dtype;

const TINY_PGCN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/tiny/pgcn_tiny_T26.weights.safetensors"
);

/// Raw (dtype, shape, bytes) tensors, serialised.
fn serialize(tensors: &BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>) -> Vec<u8> {
    let views = tensors.iter().map(|(k, (d, s, b))| {
        (
            k.clone(),
            safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
        )
    });
    safetensors::serialize(views, None).unwrap()
}

fn f32_bytes(t: &HostTensor) -> Vec<u8> {
    t.data().iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The tiny PGCN checkpoint as editable raw tensors (all f32).
fn tiny_pgcn_tensors() -> BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)> {
    tensors_of(TINY_PGCN)
}

/// Every tensor of a committed checkpoint, as f32 bytes to edit and serialize again.
fn tensors_of(path: &str) -> BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)> {
    let file = WeightFile::open(path).unwrap();
    file.names()
        .map(|n| {
            let t = &file.tensor(n).unwrap();
            (
                n.to_string(),
                (Dtype::F32, t.shape().to_vec(), f32_bytes(t)),
            )
        })
        .collect()
}

fn load_problems(bytes: &[u8], layout: &Layout) -> Vec<WeightProblem> {
    let file = WeightFile::from_bytes(bytes, "test.safetensors").unwrap();
    match MotionEncoder::load_encoder_only(&file, &Reference, layout) {
        Err(Error::Weights { problems, origin }) => {
            assert_eq!(origin, "test.safetensors");
            problems
        }
        Err(e) => panic!("expected weight problems, got {e}"),
        Ok(_) => panic!("expected weight problems, the checkpoint loaded"),
    }
}

#[test]
fn the_committed_tiny_checkpoints_load_and_are_recognised() {
    for (case, kind) in [
        ("pgcn_tiny_T26", ModelKind::Pgcn),
        ("tfgcn_tiny_T23", ModelKind::Tfgcn),
        ("mmgcn_tiny_T27", ModelKind::Mmgcn),
    ] {
        let f = common::fixtures::tiny(case);
        assert_eq!(ModelKind::recognise(&f.weights).unwrap(), kind, "{case}");
        assert!(
            !f.weights.counters().is_empty(),
            "{case}: num_batches_tracked set aside"
        );
        MotionEncoder::load_encoder_only(&f.weights, &Reference, &Layout::bimacs()).unwrap();
    }
}

#[test]
fn missing_extra_and_misshapen_names_are_all_listed() {
    let mut t = tiny_pgcn_tensors();
    t.remove("l3.gcn1.conv_b.1.weight").unwrap();
    t.remove("l7.tcn1.bn.running_var").unwrap();
    t.insert(
        "l3.gcn1.extra.weight".into(),
        (
            Dtype::F32,
            vec![2],
            f32_bytes(&HostTensor::new([2], vec![1.0, 2.0])),
        ),
    );
    let wrong = HostTensor::new([9], vec![0.5; 9]);
    t.insert(
        "l5.gcn1.bn.weight".into(),
        (Dtype::F32, vec![9], f32_bytes(&wrong)),
    );
    let problems = load_problems(&serialize(&t), &Layout::bimacs());
    let text: Vec<String> = problems.iter().map(ToString::to_string).collect();
    eprintln!("{}", text.join("\n"));
    assert_eq!(problems.len(), 4, "{text:#?}");
    assert!(problems.contains(&WeightProblem::Missing {
        name: "l3.gcn1.conv_b.1.weight".into(),
        expected: "shape [2, 8, 1, 1]".into()
    }));
    assert!(problems.contains(&WeightProblem::Missing {
        name: "l7.tcn1.bn.running_var".into(),
        expected: "shape [16]".into()
    }));
    assert!(problems.contains(&WeightProblem::Misshapen {
        name: "l5.gcn1.bn.weight".into(),
        expected: vec![16],
        found: vec![9]
    }));
    assert!(problems.contains(&WeightProblem::Unused {
        name: "l3.gcn1.extra.weight".into(),
        shape: vec![2]
    }));
    // The error's message lists each of them, one per line.
    let file = WeightFile::from_bytes(&serialize(&t), "test.safetensors").unwrap();
    let msg = MotionEncoder::load_encoder_only(&file, &Reference, &Layout::bimacs())
        .unwrap_err()
        .to_string();
    assert!(
        msg.starts_with("test.safetensors: 4 problem(s) with the weights:"),
        "{msg}"
    );
    assert!(
        msg.contains("missing `l3.gcn1.conv_b.1.weight` (expected shape [2, 8, 1, 1])"),
        "{msg}"
    );
    assert!(
        msg.contains("`l5.gcn1.bn.weight` has shape [9], expected [16]"),
        "{msg}"
    );
    assert!(msg.contains("unused `l3.gcn1.extra.weight` [2]"), "{msg}");
}

#[test]
fn a_missing_width_giving_name_is_reported_without_a_cascade() {
    let mut t = tiny_pgcn_tensors();
    t.remove("l2.gcn1.conv_d.0.weight").unwrap();
    let problems = load_problems(&serialize(&t), &Layout::bimacs());
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(
        matches!(&problems[0], WeightProblem::Missing { name, .. } if name == "l2.gcn1.conv_d.0.weight")
    );
}

#[test]
fn a_graph_whose_node_count_differs_from_the_weights_is_refused() {
    let bimacs = Layout::bimacs();
    let layout = Layout::new(
        "25 nodes",
        (0..25).map(|i| format!("n{i}")).collect(),
        bimacs.graph().inward().to_vec(),
        3,
        false,
        bimacs.classes().to_vec(),
    )
    .unwrap();
    let bytes = std::fs::read(TINY_PGCN).unwrap();
    let problems = load_problems(&bytes, &layout);
    let text: Vec<String> = problems.iter().map(ToString::to_string).collect();
    // data_bn has 78 = 3 * 26 channels, each PA is (3, 26, 26).
    assert!(
        text.iter()
            .any(|p| p.contains("`data_bn.weight` has shape [78], expected [75]")),
        "{text:#?}"
    );
    assert!(
        text.iter()
            .any(|p| p.contains("`l1.gcn1.PA` has shape [3, 26, 26], expected [3, 25, 25]")),
        "{text:#?}"
    );
}

#[test]
fn truncated_and_foreign_files_are_refused_clearly() {
    let bytes = std::fs::read(TINY_PGCN).unwrap();
    for cut in [4, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = WeightFile::from_bytes(&bytes[..cut], "cut.safetensors")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cut.safetensors: not a readable safetensors file"),
            "cut at {cut}: {e}"
        );
    }
    let e = WeightFile::from_bytes(b"PK\x03\x04 this is a zip, not safetensors", "model.pt")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("model.pt: not a readable safetensors file"),
        "{e}"
    );
    let e = WeightFile::open("/nonexistent/weights.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/weights.safetensors") && e.contains("No such file"),
        "{e}"
    );
}

#[test]
fn a_file_read_from_disk_gives_the_values_its_bytes_give() {
    // Names out of offset order, every stored dtype, an f64 value no f32 holds.
    let mut t = BTreeMap::new();
    let wide = [0.1f64, -1e300, 3.0];
    t.insert(
        "z.first".to_string(),
        (
            Dtype::F64,
            vec![3],
            wide.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ),
    );
    let narrow = HostTensor::new([2, 3], vec![1.0, -2.5, 3.25, 1e-38, 7.0, -0.0]);
    t.insert(
        "a.last".to_string(),
        (Dtype::F32, vec![2, 3], f32_bytes(&narrow)),
    );
    let halves = [0.5f32, 2.0].map(|v| half::f16::from_f32(v).to_le_bytes());
    t.insert("m.half".to_string(), (Dtype::F16, vec![2], halves.concat()));
    let bytes = serialize(&t);
    let path = common::scratch_dir("weights-disk").join("w.safetensors");
    std::fs::write(&path, &bytes).unwrap();
    let disk = WeightFile::open(&path).unwrap();
    let memory = WeightFile::from_bytes(&bytes, "memory").unwrap();
    assert_eq!(
        disk.names().collect::<Vec<_>>(),
        ["a.last", "m.half", "z.first"]
    );
    for name in ["a.last", "m.half", "z.first"] {
        let (d, m) = (
            disk.get(name).unwrap().unwrap(),
            memory.get(name).unwrap().unwrap(),
        );
        assert_eq!(
            (d.dtype, d.tensor.shape()),
            (m.dtype, m.tensor.shape()),
            "{name}"
        );
        assert_eq!(d.tensor.data(), m.tensor.data(), "{name}");
        assert_eq!(d.exact().data(), m.exact().data(), "{name}");
        assert_eq!(disk.info(name), memory.info(name), "{name}");
    }
    assert_eq!(disk.exact("z.first").unwrap().data(), wide);
    assert_eq!(disk.tensor("a.last").unwrap().data(), narrow.data());
    assert!(disk.get("absent").unwrap().is_none());
    // Not a regular file (a pipe, as `<(cat w.safetensors)` gives): read whole, the same values.
    #[cfg(unix)]
    {
        let mut cat = std::process::Command::new("cat")
            .arg(&path)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let fd = std::os::fd::AsRawFd::as_raw_fd(cat.stdout.as_ref().unwrap());
        let piped = WeightFile::open(format!("/proc/self/fd/{fd}")).unwrap();
        assert_eq!(piped.exact("z.first").unwrap().data(), wide);
        cat.wait().unwrap();
    }
    let e = WeightFile::open(path.parent().unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("Is a directory"), "{e}");
    let e = disk.tensor("absent").unwrap_err().to_string();
    assert!(
        e.contains("w.safetensors") && e.contains("no tensor named `absent`"),
        "{e}"
    );

    // The same cuts `from_bytes` refuses, refused on disk with the path named.
    for cut in [0, 4, 20, bytes.len() - 1] {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let e = WeightFile::open(&path).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "{}: not a readable safetensors file",
                path.display()
            )),
            "cut at {cut}: {e}"
        );
    }
}

#[test]
fn a_checkpoint_cut_after_it_was_opened_is_a_named_problem_not_a_panic() {
    let path = common::scratch_dir("weights-cut").join("pgcn.safetensors");
    std::fs::copy(TINY_PGCN, &path).unwrap();
    let file = WeightFile::open(&path).unwrap();
    let len = std::fs::metadata(&path).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    let unreadable: Vec<String> = file
        .names()
        .filter_map(|n| file.get(n).err().map(|e| e.to_string()))
        .collect();
    assert!(
        !unreadable.is_empty(),
        "the tensors past the cut are errors"
    );
    assert!(
        unreadable[0].contains("cannot read its values"),
        "{}",
        unreadable[0]
    );
    let problems = match MotionEncoder::load_encoder_only(&file, &Reference, &Layout::bimacs()) {
        Err(Error::Weights { problems, .. }) => problems,
        other => panic!("expected weight problems, got {:?}", other.err()),
    };
    assert!(
        problems
            .iter()
            .any(|p| matches!(p, WeightProblem::Invalid { message, .. }
            if message.contains("cannot read its values"))),
        "{problems:?}"
    );
}

#[test]
fn unsupported_dtypes_and_non_finite_values_are_named() {
    let mut t = BTreeMap::new();
    t.insert(
        "l1.gcn1.conv_a.0.weight".to_string(),
        (Dtype::I32, vec![2], vec![0u8; 8]),
    );
    t.insert(
        "l1.gcn1.conv_a.0.bias".to_string(),
        (Dtype::U8, vec![2], vec![0u8; 2]),
    );
    let e = WeightFile::from_bytes(&serialize(&t), "ints.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("unsupported dtype")
            && e.contains("`l1.gcn1.conv_a.0.weight` is I32")
            && e.contains("`l1.gcn1.conv_a.0.bias` is U8"),
        "{e}"
    );

    let mut t = BTreeMap::new();
    let bad = HostTensor::new([3], vec![1.0, f32::NAN, 2.0]);
    t.insert(
        "data_bn.weight".to_string(),
        (Dtype::F32, vec![3], f32_bytes(&bad)),
    );
    let e = WeightFile::from_bytes(&serialize(&t), "nan.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`data_bn.weight` holds a non-finite value (NaN) at flat index 1"),
        "{e}"
    );
}

#[test]
fn half_precision_tensors_are_upcast() {
    let vals = [1.5f32, -0.333, 65504.0, 6.1e-5];
    let f16: Vec<u8> = vals
        .iter()
        .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
        .collect();
    let bf16: Vec<u8> = vals
        .iter()
        .flat_map(|&v| half::bf16::from_f32(v).to_le_bytes())
        .collect();
    let mut t = BTreeMap::new();
    t.insert("a".to_string(), (Dtype::F16, vec![4], f16));
    t.insert("b".to_string(), (Dtype::BF16, vec![2, 2], bf16));
    t.insert(
        "bn.num_batches_tracked".to_string(),
        (Dtype::I64, vec![], vec![7, 0, 0, 0, 0, 0, 0, 0]),
    );
    let file = WeightFile::from_bytes(&serialize(&t), "half.safetensors").unwrap();
    let a = file.get("a").unwrap().unwrap();
    assert_eq!(a.dtype, StoredDtype::F16);
    for (got, want) in a.tensor.data().iter().zip(vals) {
        assert_eq!(*got, half::f16::from_f32(want).to_f32());
    }
    let b = file.get("b").unwrap().unwrap();
    assert_eq!(
        (b.dtype, b.tensor.shape()),
        (StoredDtype::BF16, &[2usize, 2][..])
    );
    assert_eq!(b.tensor.data()[0], 1.5);
    assert_eq!(file.counters(), ["bn.num_batches_tracked"]);
    assert_eq!(file.parameter_count(), 8);
    let e = ModelKind::recognise(&file).unwrap_err().to_string();
    assert!(e.contains("not a PGCN, TFGCN or MMGCN checkpoint"), "{e}");
}

#[test]
fn info_weights_lists_the_problems_and_exits_1() {
    let mut t = tiny_pgcn_tensors();
    t.remove("l9.gcn1.PA").unwrap();
    t.insert(
        "stray".into(),
        (
            Dtype::F32,
            vec![1],
            f32_bytes(&HostTensor::new([1], vec![3.0])),
        ),
    );
    let dir = std::env::temp_dir().join(format!("mmgcn-info-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, serialize(&t)).unwrap();
    let run = |path: &std::path::Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_mmgcn"))
            .args(["info", "--weights"])
            .arg(path)
            .output()
            .unwrap()
    };
    let out = run(&bad);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("model: PGCN"), "{stdout}");
    assert!(
        stdout.contains("missing `l9.gcn1.PA` (expected shape [3, 26, 26])"),
        "{stdout}"
    );
    assert!(stdout.contains("unused `stray` [1]"), "{stdout}");
    let good = run(std::path::Path::new(TINY_PGCN));
    let stdout = String::from_utf8_lossy(&good.stdout);
    assert_eq!(good.status.code(), Some(0), "{stdout}");
    assert!(stdout.contains("parameters: 111"), "{stdout}");
    assert!(
        stdout.contains("l5                      8 -> 16   stride 2"),
        "{stdout}"
    );
    let garbage = dir.join("garbage.safetensors");
    std::fs::write(&garbage, b"not a checkpoint").unwrap();
    let out = run(&garbage);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("not a readable safetensors file"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn whole_tfgcn_loading_checks_every_name_and_the_model_kind() {
    let mut t = tensors_of(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny/tfgcn_tiny_T23.weights.safetensors"
    ));
    t.remove("decoder.feature_fusion.dwconv.conv.1.running_mean")
        .unwrap();
    t.insert(
        "classifier.extra.weight".into(),
        (
            Dtype::F32,
            vec![1],
            f32_bytes(&HostTensor::new([1], vec![1.0])),
        ),
    );
    let edited = WeightFile::from_bytes(&serialize(&t), "tfgcn.safetensors").unwrap();
    let msg = mmgcn::model::Tfgcn::load(&edited, &Reference, &Layout::bimacs())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("2 problem(s)"), "{msg}");
    assert!(
        msg.contains(
            "missing `decoder.feature_fusion.dwconv.conv.1.running_mean` (expected shape [64])"
        ),
        "{msg}"
    );
    assert!(
        msg.contains("unused `classifier.extra.weight` [1]"),
        "{msg}"
    );
    let pgcn = WeightFile::open(TINY_PGCN).unwrap();
    let msg = mmgcn::model::Tfgcn::load(&pgcn, &Reference, &Layout::bimacs())
        .unwrap_err()
        .to_string();
    assert!(msg.ends_with("holds a PGCN checkpoint, not TFGCN"), "{msg}");
}

#[test]
fn a_negative_batch_norm_variance_is_reported_once_by_name() {
    let mut t = tiny_pgcn_tensors();
    let name = "l2.tcn1.bn.running_var";
    let mut var = HostTensor::new([8], vec![1.0; 8]);
    var.data_mut()[3] = -1.0;
    t.insert(name.into(), (Dtype::F32, vec![8], f32_bytes(&var)));
    let problems = load_problems(&serialize(&t), &Layout::bimacs());
    assert_eq!(problems.len(), 1, "{problems:#?}");
    let text = problems[0].to_string();
    assert!(
        text.starts_with("`l2.tcn1.bn.running_var`: ") && text.contains("running_var[3] + eps"),
        "{text}"
    );
}

#[test]
fn mmgcn_image_branch_problems_are_listed_by_name() {
    let mut t = tensors_of(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny/mmgcn_tiny_T27.weights.safetensors"
    ));
    t.remove("image_encoder.inception4c.branch3.1.conv3d.weight")
        .unwrap();
    let conv1 = t.get_mut("image_encoder.conv1.conv3d.weight").unwrap();
    conv1.1 = vec![8, 3, 3, 7 * 7]; // rank 4: not a Conv3d weight
    t.insert(
        "image_extractor.extra".into(),
        (
            Dtype::F32,
            vec![1],
            f32_bytes(&HostTensor::new([1], vec![1.0])),
        ),
    );
    let file = WeightFile::from_bytes(&serialize(&t), "mm.safetensors").unwrap();
    let e = mmgcn::model::Model::load(&file, &Reference, None, None).unwrap_err();
    let Error::Weights { problems, .. } = &e else {
        panic!("expected weight problems, got {e}")
    };
    let text = e.to_string();
    eprintln!("{text}");
    assert_eq!(problems.len(), 3, "{text}");
    assert!(
        text.contains("missing `image_encoder.inception4c.branch3.1.conv3d.weight`"),
        "{text}"
    );
    assert!(
        text.contains("`image_encoder.conv1.conv3d.weight`") && text.contains("Conv3d"),
        "{text}"
    );
    assert!(text.contains("unused `image_extractor.extra`"), "{text}");
}

#[test]
fn a_pgcn_head_fuse_conv_of_the_wrong_width_is_named() {
    // The head's 3x1 conv reads [x, four branches]; one input channel short must be named,
    // not split at the wrong place.
    let mut t = tiny_pgcn_tensors();
    let name = "head.convpsp.1.weight";
    let (dtype, shape, _) = t.get(name).unwrap().clone();
    let short = vec![shape[0], shape[1] - 1, shape[2], shape[3]];
    let zeros = f32_bytes(&HostTensor::zeros(short.clone()));
    t.insert(name.to_string(), (dtype, short, zeros));
    let file = WeightFile::from_bytes(&serialize(&t), "test.safetensors").unwrap();
    let problems = match mmgcn::model::Pgcn::load(&file, &Reference, &Layout::bimacs()) {
        Err(Error::Weights { problems, .. }) => problems,
        Err(e) => panic!("expected weight problems, got {e}"),
        Ok(_) => panic!("a short fuse conv must not load"),
    };
    assert!(
        matches!(&problems[..], [WeightProblem::Invalid { name: n, message }]
            if n == name && message.contains(&format!("{}", shape[1]))),
        "{problems:#?}"
    );
}

#[test]
fn a_pose_projection_of_the_wrong_width_is_named() {
    // The paper's encoding variant: the projection must give what the refinement takes
    // beyond the image features, and take a multiple of 6.
    let tensors = tensors_of(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/variants/mmgcn_projected_tiny_T27.weights.safetensors"
    ));
    let (_, shape, _) = tensors["pose_projection.weight"].clone();
    for (cout, cin, what) in [
        (shape[0] - 1, shape[1], "gives 63 channels"),
        (shape[0], shape[1] - 1, "multiple of 2 x 3 input channels"),
    ] {
        let mut t = tensors.clone();
        let w = HostTensor::zeros(vec![cout, cin, 1, 1]);
        t.insert(
            "pose_projection.weight".into(),
            (Dtype::F32, w.shape().to_vec(), f32_bytes(&w)),
        );
        let b = HostTensor::zeros(vec![cout]);
        t.insert(
            "pose_projection.bias".into(),
            (Dtype::F32, vec![cout], f32_bytes(&b)),
        );
        let file = WeightFile::from_bytes(&serialize(&t), "mm.safetensors").unwrap();
        let e = mmgcn::model::Model::load(&file, &Reference, None, None).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("pose_projection.weight") && text.contains(what),
            "{cout}x{cin}: {text}"
        );
    }
}
