//! A procedurally generated sequence with ground truth, so the CLI's first command does
//! something real with no files: one right hand (the authors mirror left-hand samples onto the
//! right arm) approaches a bottle, lifts it, pours into a cup, places it back and retreats,
//! with idle time around it. Coordinates in millimetres in a camera frame (x right, y down,
//! z away), 30 fps, with a little seeded sensor noise.

use mmgcn_reference::HostTensor;

use crate::inputs::Sequence;

/// Node indices used (MODEL.md's layout).
const NOSE: usize = 0;
const NECK: usize = 1;
const R_SHOULDER: usize = 2;
const R_ELBOW: usize = 3;
const R_WRIST: usize = 4;
const MID_HIP: usize = 5;
const R_HIP: usize = 6;
const L_HIP: usize = 7;
const R_EYE: usize = 8;
const L_EYE: usize = 9;
const R_EAR: usize = 10;
const L_EAR: usize = 11;
const BOWL: usize = 12;
const BOTTLE: usize = 18;
const CUP: usize = 19;

/// The script: (label, frames, wrist target at the end of the phase, bottle held).
const PHASES: [(i64, usize, [f32; 3], bool); 7] = [
    (0, 45, [250.0, 150.0, 1000.0], false), // idle, hand resting
    (1, 40, [420.0, 60.0, 820.0], false),   // approach the bottle
    (3, 30, [420.0, -120.0, 820.0], true),  // lift it
    (6, 60, [180.0, -110.0, 800.0], true),  // pour over the cup
    (4, 35, [420.0, 60.0, 820.0], true),    // place it back
    (2, 40, [250.0, 150.0, 1000.0], false), // retreat
    (0, 50, [250.0, 150.0, 1000.0], false), // idle
];

/// Smooth 0 -> 1.
fn ease(u: f32) -> f32 {
    0.5 - 0.5 * (std::f32::consts::PI * u.clamp(0.0, 1.0)).cos()
}

/// The demo sequence: (1, 3, 300, 26, 1) motion and its 300 labels.
pub fn demo_sequence(seed: u64) -> Sequence {
    let t: usize = PHASES.iter().map(|p| p.1).sum();
    let v = 26;
    let mut data = vec![0f32; 3 * t * v];
    let mut labels = Vec::with_capacity(t);
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut noise = |scale: f32| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0 * scale
    };
    let body: [(usize, [f32; 3]); 11] = [
        (NOSE, [0.0, -420.0, 1150.0]),
        (NECK, [0.0, -300.0, 1150.0]),
        (R_SHOULDER, [160.0, -290.0, 1150.0]),
        (MID_HIP, [0.0, 150.0, 1150.0]),
        (R_HIP, [100.0, 150.0, 1150.0]),
        (L_HIP, [-100.0, 150.0, 1150.0]),
        (R_EYE, [35.0, -450.0, 1120.0]),
        (L_EYE, [-35.0, -450.0, 1120.0]),
        (R_EAR, [75.0, -440.0, 1170.0]),
        (L_EAR, [-75.0, -440.0, 1170.0]),
        (R_ELBOW, [0.0; 3]), // placed from the wrist below
    ];
    let bowl = [150.0, 80.0, 800.0];
    let cup = [180.0, 40.0, 780.0];
    let bottle_rest = [420.0, 40.0, 820.0];
    let mut put = |f: usize, n: usize, p: [f32; 3]| {
        for c in 0..3 {
            data[(c * t + f) * v + n] = p[c];
        }
    };
    let mut frame = 0;
    let mut wrist = PHASES[0].2;
    for &(label, len, target, held) in &PHASES {
        let from = wrist;
        for k in 0..len {
            let u = ease((k + 1) as f32 / len as f32);
            let mut w: [f32; 3] = std::array::from_fn(|c| from[c] + (target[c] - from[c]) * u);
            if label == 6 {
                // Pouring: the wrist rolls, which moves it in a small arc.
                w[1] += 25.0 * (u * std::f32::consts::PI).sin();
            }
            let jitter = |x: [f32; 3], s: f32, n: &mut dyn FnMut(f32) -> f32| x.map(|c| c + n(s));
            for &(node, p) in &body[..10] {
                put(frame, node, jitter(p, 3.0, &mut noise));
            }
            let shoulder = body[2].1;
            let elbow = [
                (shoulder[0] + w[0]) / 2.0 + 40.0,
                (shoulder[1] + w[1]) / 2.0 + 60.0,
                (shoulder[2] + w[2]) / 2.0,
            ];
            put(frame, R_ELBOW, jitter(elbow, 4.0, &mut noise));
            put(frame, R_WRIST, jitter(w, 4.0, &mut noise));
            put(frame, BOWL, jitter(bowl, 2.0, &mut noise));
            put(frame, CUP, jitter(cup, 2.0, &mut noise));
            let bottle = if held {
                [w[0], w[1] - 20.0, w[2]]
            } else {
                bottle_rest
            };
            put(frame, BOTTLE, jitter(bottle, 2.0, &mut noise));
            labels.push(label);
            frame += 1;
        }
        wrist = target;
    }
    Sequence {
        name: "built-in demo (generated: approach, lift, pour, place, retreat)".into(),
        motion: HostTensor::new([1, 3, t, v, 1], data),
        labels: Some(labels),
        image: None,
        frame_files: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_is_a_plausible_labelled_sequence() {
        let s = demo_sequence(1);
        assert_eq!(s.motion.shape(), &[1, 3, 300, 26, 1]);
        let labels = s.labels.unwrap();
        assert_eq!(labels.len(), 300);
        assert_eq!(&labels[..3], &[0, 0, 0]);
        assert!(labels.contains(&6) && labels.contains(&3) && labels.contains(&4));
        // Absent objects are all zeros; present ones and the body are not.
        let at = |c: usize, f: usize, n: usize| s.motion.data()[(c * 300 + f) * 26 + n];
        assert_eq!(
            (at(0, 10, 13), at(1, 10, 13), at(2, 10, 13)),
            (0.0, 0.0, 0.0)
        );
        assert!(at(2, 10, BOTTLE) > 500.0 && at(2, 10, NECK) > 1000.0);
        // The bottle is lifted while held.
        assert!(at(1, 110, BOTTLE) < at(1, 10, BOTTLE) - 100.0);
        assert!(s.motion.data().iter().all(|x| x.is_finite()));
    }
}
