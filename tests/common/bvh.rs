//! BVH recordings written for the tests: a CMU-named skeleton moving by seeded sinusoids.

use rand::Rng;

/// CMU's joint names for a skeleton the built-in `humanoid` layout covers (its `Hips`,
/// `Spine1`, `Neck`, and `RightUpLeg` ... `LeftHand`), with `Spine`, `Head` and the
/// clavicles (`RightShoulder`, which the layout must not take for its shoulder) between.
/// Each entry: name, parent index, offset (centimetres); depth first, as a file lists them.
pub const CMU_SKELETON: [(&str, Option<usize>, [f64; 3]); 20] = [
    ("Hips", None, [0.0, 0.0, 0.0]),
    ("Spine", Some(0), [0.0, 10.0, 0.0]),
    ("Spine1", Some(1), [0.0, 15.0, 0.0]),
    ("Neck", Some(2), [0.0, 25.0, 0.0]),
    ("Head", Some(3), [0.0, 10.0, 0.0]),
    ("Head_top", Some(4), [0.0, 12.0, 0.0]),
    ("RightShoulder", Some(2), [-5.0, 20.0, 0.0]),
    ("RightArm", Some(6), [-15.0, 0.0, 0.0]),
    ("RightForeArm", Some(7), [-28.0, 0.0, 0.0]),
    ("RightHand", Some(8), [-25.0, 0.0, 0.0]),
    ("LeftShoulder", Some(2), [5.0, 20.0, 0.0]),
    ("LeftArm", Some(10), [15.0, 0.0, 0.0]),
    ("LeftForeArm", Some(11), [28.0, 0.0, 0.0]),
    ("LeftHand", Some(12), [25.0, 0.0, 0.0]),
    ("RightUpLeg", Some(0), [-9.0, -5.0, 0.0]),
    ("RightLeg", Some(14), [0.0, -42.0, 0.0]),
    ("RightFoot", Some(15), [0.0, -40.0, 0.0]),
    ("LeftUpLeg", Some(0), [9.0, -5.0, 0.0]),
    ("LeftLeg", Some(17), [0.0, -42.0, 0.0]),
    ("LeftFoot", Some(18), [0.0, -40.0, 0.0]),
];

/// `frames` frames of the CMU-named skeleton `frame_time` seconds apart: the root walking
/// along X from (300, 95, -200) with its height swaying, every joint turning by seeded
/// sinusoids of up to 40 degrees about each axis (CMU's `Zrotation Yrotation Xrotation`
/// order, the root's position first).
pub fn cmu_like(frames: usize, frame_time: f64, seed: u64) -> String {
    let mut rng = super::rng(seed);
    let mut text = String::from("HIERARCHY\n");
    let mut depth = Vec::new();
    for (j, (name, parent, offset)) in CMU_SKELETON.iter().enumerate() {
        while depth.last().is_some_and(|&d| Some(d) != *parent) {
            depth.pop();
            text.push_str(&format!("{}}}\n", "  ".repeat(depth.len())));
        }
        let pad = "  ".repeat(depth.len());
        let kind = if parent.is_none() { "ROOT" } else { "JOINT" };
        text.push_str(&format!("{pad}{kind} {name}\n{pad}{{\n"));
        text.push_str(&format!(
            "{pad}  OFFSET {} {} {}\n",
            offset[0], offset[1], offset[2]
        ));
        let channels = if parent.is_none() {
            "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
        } else {
            "CHANNELS 3 Zrotation Yrotation Xrotation"
        };
        text.push_str(&format!("{pad}  {channels}\n"));
        depth.push(j);
    }
    while depth.pop().is_some() {
        text.push_str(&format!("{}}}\n", "  ".repeat(depth.len())));
    }
    let waves: Vec<[f64; 3]> = (0..CMU_SKELETON.len() * 3)
        .map(|_| {
            [
                rng.random_range(-40.0..40.0),
                rng.random_range(0.5..3.0),
                rng.random_range(0.0..6.3),
            ]
        })
        .collect();
    text.push_str(&format!(
        "MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n"
    ));
    for f in 0..frames {
        let s = f as f64 * frame_time;
        let mut row = vec![300.0 + 120.0 * s, 95.0 + 3.0 * (2.0 * s).sin(), -200.0];
        row.extend(waves.iter().map(|[a, w, p]| a * (w * s + p).sin()));
        let row: Vec<String> = row.iter().map(|x| format!("{x:.6}")).collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    text
}
