//! The generated scenes in the IKEA ASM graph's form: the body as the 13 joints of the
//! authors' `graph/ikea.py` and the objects as its 7 part nodes, in 2-D pixels through the
//! paper's 480x640 scene camera, with the scenes' own 14 classes (the layout `ikea_scenes`,
//! `layouts/ikea_scenes.json`). What a model of that graph trains and is checked on here.
//!
//! The scenes model the right arm only: the left shoulder is the right one mirrored through
//! the neck, and the left elbow and wrist hang along the torso's left side towards the left
//! hip. Each part node stands for one of two objects (the first present), an absent one
//! staying at zero as in the 3-D scenes.

use super::*;
use crate::HostTensor;
use crate::layout::Layout;
use crate::scenes::camera::Camera;

/// The layout of [`ikea_style`]'s output.
pub fn layout() -> Layout {
    Layout::from_json(
        include_str!("../../layouts/ikea_scenes.json"),
        "ikea_scenes (built in)",
    )
    .expect("the built-in layout is valid")
}

/// The two objects each part node stands for, the first present taken.
const PARTS: [(usize, usize); 7] = [
    (node::BOWL, node::CUP),
    (node::KNIFE, node::BANANA),
    (node::SCREWDRIVER, node::CEREALS),
    (node::CUTTINGBOARD, node::SPONGE),
    (node::WHISK, node::WOODENWEDGE),
    (node::HAMMER, node::SAW),
    (node::BOTTLE, node::HARDDRIVE),
];

/// A scene's motion (1, 3, T, 26, 1) in millimetres -> (1, 2, T, 20, 1) in pixels of the
/// paper's camera.
pub fn ikea_style(motion: &HostTensor) -> HostTensor {
    let (t, v) = (motion.shape()[2], motion.shape()[3]);
    let at = |f: usize, n: usize| -> [f32; 3] {
        std::array::from_fn(|c| motion.data()[(c * t + f) * v + n])
    };
    let camera = Camera::PAPER;
    let mut out = vec![0f32; 2 * t * 20];
    for f in 0..t {
        for (node, p) in ikea_points(f, &at).into_iter().enumerate() {
            if p == [0.0; 3] {
                continue; // absent: zero, as in the 3-D scenes
            }
            let (col, row) = camera.project(p);
            out[f * 20 + node] = col;
            out[(t + f) * 20 + node] = row;
        }
    }
    HostTensor::new([1, 2, t, 20, 1], out)
}

/// The 20 IKEA-graph points of frame `f`, in millimetres.
fn ikea_points(f: usize, at: &impl Fn(usize, usize) -> [f32; 3]) -> [[f32; 3]; 20] {
    let lerp = |a: [f32; 3], b: [f32; 3], u: f32| std::array::from_fn(|c| a[c] + u * (b[c] - a[c]));
    let neck = at(f, node::NECK);
    let r_shoulder = at(f, node::R_SHOULDER);
    let l_shoulder: [f32; 3] = std::array::from_fn(|c| 2.0 * neck[c] - r_shoulder[c]);
    let l_hip = at(f, node::L_HIP);
    let mut p = [[0f32; 3]; 20];
    let joints = [
        node::NOSE,
        node::L_EYE,
        node::R_EYE,
        node::L_EAR,
        node::R_EAR,
    ];
    for (i, &j) in joints.iter().enumerate() {
        p[i] = at(f, j);
    }
    p[5] = l_shoulder;
    p[6] = r_shoulder;
    p[7] = lerp(l_shoulder, l_hip, 0.5);
    p[8] = at(f, node::R_ELBOW);
    p[9] = lerp(l_shoulder, l_hip, 0.9);
    p[10] = at(f, node::R_WRIST);
    p[11] = l_hip;
    p[12] = at(f, node::R_HIP);
    for (k, &(a, b)) in PARTS.iter().enumerate() {
        let first = at(f, a);
        p[13 + k] = if first != [0.0; 3] { first } else { at(f, b) };
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_scene_in_the_ikea_graph() {
        let s = demo_scene();
        let m = ikea_style(&s.motion);
        let t = s.motion.shape()[2];
        assert_eq!(m.shape(), &[1, 2, t, 20, 1]);
        assert!(crate::model::check_motion(&m, &layout()).is_ok());
        // The body is in the picture.
        for node in 0..13 {
            let (col, row) = (m.data()[node], m.data()[t * 20 + node]);
            assert!(
                (0.0..640.0).contains(&col) && (0.0..480.0).contains(&row),
                "{node}: {col}, {row}"
            );
        }
        // The demo pours from a bottle into a cup: both part nodes are present.
        assert!(m.data()[13] != 0.0 && m.data()[19] != 0.0);
        assert_eq!(layout().num_classes(), 14);
        assert_eq!(layout().graph(), Layout::ikea().graph());
    }
}
