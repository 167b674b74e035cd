//! The camera of a generated scene: an RGB picture of one frame from a fixed pinhole camera at
//! the origin of the scene's coordinates (x right, y down, z away, millimetres), as MMGCN's
//! image branch sees a recording. It shows the table, every present object as a shaded shape
//! in its own colour, and the body with the right arm and hand posed by the skeleton; the
//! light, the wall and clothing colours and the sensor noise are drawn from the scene's seed.
//!
//! Shapes are ray-cast per pixel over each shape's screen rectangle with a depth buffer, so
//! near things hide far ones (a lifted tool passes in front of the body). A frame is a pure
//! function of (seed, motion, frame, size): the same on every machine.

use mmgcn_reference::HostTensor;

use super::node::*;
use super::{NODES, Rng, table_height};
use crate::io::frames::{rgb_frames, sampled_frames};

/// Focal length as a fraction of the image width (about 85 degrees across).
const FOCAL_PER_WIDTH: f32 = 0.55;
/// The principal point's height as a fraction of the image height: the scene sits in the
/// upper middle, the table in the lower part.
const CENTRE_ROW: f32 = 0.6;
/// Nodes nearer the camera than this (mm) are missing detections (all zeros), not drawn.
const NEAREST: f32 = 100.0;

/// Half extents (mm) and colour of each object, by node: round things are ellipsoids, flat
/// and boxy things boxes.
fn object_shape(node: usize) -> (Kind, [f32; 3], [f32; 3]) {
    use Kind::{Box, Ellipsoid};
    let rgb = |r: u8, g: u8, b: u8| [r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0];
    match node {
        BOWL => (Ellipsoid, [80.0, 40.0, 80.0], rgb(200, 60, 50)),
        KNIFE => (Box, [90.0, 6.0, 12.0], rgb(185, 185, 195)),
        SCREWDRIVER => (Ellipsoid, [14.0, 55.0, 14.0], rgb(230, 200, 40)),
        CUTTINGBOARD => (Box, [150.0, 10.0, 100.0], rgb(190, 140, 80)),
        WHISK => (Ellipsoid, [28.0, 55.0, 28.0], rgb(205, 205, 215)),
        HAMMER => (Box, [22.0, 55.0, 18.0], rgb(110, 70, 40)),
        BOTTLE => (Ellipsoid, [32.0, 55.0, 32.0], rgb(40, 150, 70)),
        CUP => (Ellipsoid, [38.0, 42.0, 38.0], rgb(50, 90, 200)),
        BANANA => (Ellipsoid, [75.0, 12.0, 22.0], rgb(240, 220, 60)),
        CEREALS => (Box, [60.0, 50.0, 25.0], rgb(230, 130, 30)),
        SPONGE => (Box, [45.0, 10.0, 30.0], rgb(150, 220, 60)),
        WOODENWEDGE => (Box, [45.0, 45.0, 30.0], rgb(215, 175, 115)),
        SAW => (Box, [120.0, 6.0, 40.0], rgb(140, 150, 165)),
        HARDDRIVE => (Box, [70.0, 10.0, 50.0], rgb(70, 70, 85)),
        _ => unreachable!("node {node} is not an object"),
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Ellipsoid,
    Box,
}

/// One shape: centre, half extents (axis-aligned), linear RGB colour in [0, 1].
#[derive(Clone, Copy, Debug)]
struct Shape {
    kind: Kind,
    centre: [f32; 3],
    half: [f32; 3],
    colour: [f32; 3],
}

impl Shape {
    /// The nearest hit of the ray `t * d` (t > 0) and the surface normal there.
    fn hit(&self, d: [f32; 3]) -> Option<(f32, [f32; 3])> {
        match self.kind {
            Kind::Ellipsoid => self.hit_ellipsoid(d),
            Kind::Box => self.hit_box(d),
        }
    }

    fn hit_ellipsoid(&self, d: [f32; 3]) -> Option<(f32, [f32; 3])> {
        // In the ellipsoid's unit-sphere space: origin o = -c / r, direction d / r.
        let o: [f32; 3] = std::array::from_fn(|i| -self.centre[i] / self.half[i]);
        let e: [f32; 3] = std::array::from_fn(|i| d[i] / self.half[i]);
        let (a, b, c) = (dot(e, e), dot(o, e), dot(o, o) - 1.0);
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        if t <= 0.0 {
            return None;
        }
        let n =
            std::array::from_fn(|i| (t * d[i] - self.centre[i]) / (self.half[i] * self.half[i]));
        Some((t, normalize(n)))
    }

    fn hit_box(&self, d: [f32; 3]) -> Option<(f32, [f32; 3])> {
        let (mut near, mut far, mut axis) = (0.0f32, f32::INFINITY, 0);
        for (i, &di) in d.iter().enumerate() {
            let (lo, hi) = (self.centre[i] - self.half[i], self.centre[i] + self.half[i]);
            if di.abs() < 1e-12 {
                if 0.0 < lo || 0.0 > hi {
                    return None;
                }
                continue;
            }
            let (t0, t1) = ((lo / di).min(hi / di), (lo / di).max(hi / di));
            if t0 > near {
                (near, axis) = (t0, i);
            }
            far = far.min(t1);
        }
        if near <= 0.0 || near > far {
            return None;
        }
        let mut n = [0.0; 3];
        n[axis] = -d[axis].signum();
        Some((near, n))
    }

    /// The corners of the shape's bounding box.
    fn corners(&self) -> impl Iterator<Item = [f32; 3]> + '_ {
        (0..8).map(|k| {
            std::array::from_fn(|i| {
                let s = if k >> i & 1 == 1 { 1.0 } else { -1.0 };
                self.centre[i] + s * self.half[i]
            })
        })
    }
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt().max(1e-20);
    a.map(|x| x / n)
}

/// What the seed draws for the camera: light, colours and noise. Drawn from its own stream,
/// so the motion of a seed is the same with or without pictures.
#[derive(Clone, Debug)]
struct Look {
    /// Towards the light (y < 0: from above).
    light: [f32; 3],
    light_gain: f32,
    ambient: f32,
    wall_top: [f32; 3],
    wall_bottom: [f32; 3],
    table: [f32; 3],
    shirt: [f32; 3],
    skin: [f32; 3],
    /// Standard deviation of the per-pixel noise, in [0, 1] units.
    noise: f32,
}

impl Look {
    fn of(seed: u64) -> Look {
        let mut rng = Rng::new(seed ^ 0x00CA_3E4A_00F4_A3E5);
        let colour = |rng: &mut Rng, lo: f32, hi: f32| -> [f32; 3] {
            std::array::from_fn(|_| rng.uniform(lo, hi))
        };
        let light = normalize([rng.uniform(-0.6, 0.6), -1.0, rng.uniform(-0.8, -0.1)]);
        let skins = [[0.93, 0.76, 0.62], [0.80, 0.60, 0.45], [0.55, 0.38, 0.26]];
        Look {
            light,
            light_gain: rng.uniform(0.6, 0.95),
            ambient: rng.uniform(0.2, 0.4),
            wall_top: colour(&mut rng, 0.55, 0.85),
            wall_bottom: colour(&mut rng, 0.35, 0.6),
            table: colour(&mut rng, 0.3, 0.55),
            shirt: colour(&mut rng, 0.1, 0.8),
            skin: skins[rng.range(0, skins.len() - 1)],
            noise: rng.uniform(0.005, 0.03),
        }
    }

    fn shade(&self, colour: [f32; 3], normal: [f32; 3]) -> [f32; 3] {
        let lambert = dot(normal, self.light).max(0.0);
        colour.map(|c| c * (self.ambient + self.light_gain * lambert))
    }
}

/// A pinhole camera at the origin looking along +z, for pictures of `height` x `width`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub height: usize,
    pub width: usize,
}

impl Camera {
    /// The largest side `new` accepts: a frame of that square is 48 MiB of RGB.
    pub const MAX_SIDE: usize = 4096;

    /// A camera for pictures of `height` x `width`, each side in 1..=[`Camera::MAX_SIDE`].
    pub fn new(height: usize, width: usize) -> crate::Result<Camera> {
        if !(1..=Self::MAX_SIDE).contains(&height) || !(1..=Self::MAX_SIDE).contains(&width) {
            return Err(crate::Error::Invalid {
                what: "frame size".into(),
                message: format!(
                    "{height}x{width}: each side must be 1 to {} pixels (the paper's is 480x640)",
                    Self::MAX_SIDE
                ),
            });
        }
        Ok(Camera { height, width })
    }

    /// The training size of the generated frames.
    pub const TRAINING: Camera = Camera {
        height: 120,
        width: 160,
    };
    /// The paper's size.
    pub const PAPER: Camera = Camera {
        height: 480,
        width: 640,
    };

    fn focal(&self) -> f32 {
        FOCAL_PER_WIDTH * self.width as f32
    }

    /// Pixel coordinates (column, row) of a point in front of the camera.
    pub fn project(&self, p: [f32; 3]) -> (f32, f32) {
        let f = self.focal();
        (
            0.5 * self.width as f32 + f * p[0] / p[2],
            CENTRE_ROW * self.height as f32 + f * p[1] / p[2],
        )
    }

    /// The ray through the centre of pixel (column, row), with z = 1.
    fn ray(&self, col: usize, row: usize) -> [f32; 3] {
        let f = self.focal();
        [
            (col as f32 + 0.5 - 0.5 * self.width as f32) / f,
            (row as f32 + 0.5 - CENTRE_ROW * self.height as f32) / f,
            1.0,
        ]
    }

    /// The picture of `frame` of a scene's motion (1, 3, T, 26, 1), as RGB bytes in row
    /// order (H, W, 3). `seed` is the scene's: it places the table and draws the look.
    pub fn render(&self, seed: u64, motion: &HostTensor, frame: usize) -> Vec<u8> {
        let look = Look::of(seed);
        let shapes = shapes(seed, motion, frame, &look);
        let (h, w) = (self.height, self.width);
        let mut depth = vec![f32::INFINITY; h * w];
        let mut rgb: Vec<[f32; 3]> = (0..h * w)
            .map(|i| {
                let u = (i / w) as f32 / h.max(2) as f32;
                std::array::from_fn(|c| {
                    look.wall_top[c] + (look.wall_bottom[c] - look.wall_top[c]) * u
                })
            })
            .collect();
        for s in &shapes {
            let Some((c0, c1, r0, r1)) = self.screen_rect(s) else {
                continue;
            };
            for row in r0..r1 {
                for col in c0..c1 {
                    let Some((t, n)) = s.hit(self.ray(col, row)) else {
                        continue;
                    };
                    let i = row * w + col;
                    if t < depth[i] {
                        depth[i] = t;
                        rgb[i] = look.shade(s.colour, n);
                    }
                }
            }
        }
        let mut noise = Rng::new(seed.wrapping_mul(0x1_0000_01B3) ^ frame as u64);
        let mut out = Vec::with_capacity(3 * h * w);
        for px in &rgb {
            for &c in px {
                // Two uniforms make a roughly Gaussian grain.
                let g = (noise.uniform(-1.0, 1.0) + noise.uniform(-1.0, 1.0)) * 1.22 * look.noise;
                out.push(((c + g).clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        }
        out
    }

    /// The pixel rectangle (columns c0..c1, rows r0..r1) a shape can cover, or None when it is
    /// off screen or reaches behind the camera.
    fn screen_rect(&self, s: &Shape) -> Option<(usize, usize, usize, usize)> {
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in s.corners() {
            if p[2] < 1.0 {
                return None;
            }
            let (x, y) = self.project(p);
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x), hi[1].max(y)];
        }
        let clip = |v: f32, n: usize| v.clamp(0.0, n as f32) as usize;
        let (c0, c1) = (
            clip(lo[0].floor(), self.width),
            clip(hi[0].ceil() + 1.0, self.width),
        );
        let (r0, r1) = (
            clip(lo[1].floor(), self.height),
            clip(hi[1].ceil() + 1.0, self.height),
        );
        (c0 < c1 && r0 < r1).then_some((c0, c1, r0, r1))
    }

    /// The 1 fps frames MMGCN sees of a whole scene (`sampled_frames` of its T), as
    /// (1, 3, Ti, H, W) in [0, 1], the layout `frames::load_frames` gives for image files.
    pub fn sampled(&self, seed: u64, motion: &HostTensor) -> HostTensor {
        let pictures: Vec<Vec<u8>> = sampled_frames(motion.shape()[2])
            .into_iter()
            .map(|f| self.render(seed, motion, f))
            .collect();
        rgb_frames(&pictures, self.height, self.width)
    }
}

/// The shapes of one frame: table, objects, body, arm and hand.
fn shapes(seed: u64, motion: &HostTensor, frame: usize, look: &Look) -> Vec<Shape> {
    let t = motion.shape()[2];
    let node = |n: usize| -> Option<[f32; 3]> {
        let p: [f32; 3] = std::array::from_fn(|c| motion.data()[(c * t + frame) * NODES + n]);
        (p[2] > NEAREST).then_some(p)
    };
    // The table spans the body's front from its first frame (the motion's nose), whatever
    // this frame's detections; its near edge lies between the objects and the resting hand,
    // which hangs in front of it (the generator rests the wrist a little below the top).
    let nose0: [f32; 3] = std::array::from_fn(|c| motion.data()[c * t * NODES + NOSE]);
    let table_y = table_height(seed);
    let mut out = vec![Shape {
        kind: Kind::Box,
        centre: [nose0[0] + 80.0, table_y + 20.0, nose0[2] - 380.0],
        half: [620.0, 20.0, 160.0],
        colour: look.table,
    }];
    for n in BOWL..=HARDDRIVE {
        if let Some(p) = node(n) {
            let (kind, half, colour) = object_shape(n);
            out.push(Shape {
                kind,
                centre: p,
                half,
                colour,
            });
        }
    }
    body_shapes(&node, look, &mut out);
    out
}

/// The body's shapes, for the nodes detected in this frame: torso, head, right arm, hand.
fn body_shapes(node: &dyn Fn(usize) -> Option<[f32; 3]>, look: &Look, out: &mut Vec<Shape>) {
    let sphere = |c: [f32; 3], r: f32, colour| Shape {
        kind: Kind::Ellipsoid,
        centre: c,
        half: [r; 3],
        colour,
    };
    if let (Some(neck), Some(hip)) = (node(NECK), node(MID_HIP)) {
        let c =
            std::array::from_fn(|i| 0.5 * (neck[i] + hip[i]) + if i == 1 { -20.0 } else { 0.0 });
        let half_height = 0.5 * (hip[1] - neck[1]).abs() + 40.0;
        out.push(Shape {
            kind: Kind::Ellipsoid,
            centre: c,
            half: [190.0, half_height, 110.0],
            colour: look.shirt,
        });
    }
    if let Some(nose) = node(NOSE) {
        out.push(sphere(
            [nose[0], nose[1] - 20.0, nose[2] + 60.0],
            95.0,
            look.skin,
        ));
    }
    // The right arm as a chain of spheres, sleeve to the elbow, skin below; then the hand.
    let limb =
        |a: Option<[f32; 3]>, b: Option<[f32; 3]>, r: (f32, f32), colour, out: &mut Vec<Shape>| {
            if let (Some(a), Some(b)) = (a, b) {
                for k in 0..=8 {
                    let u = k as f32 / 8.0;
                    out.push(sphere(super::lerp(a, b, u), r.0 + (r.1 - r.0) * u, colour));
                }
            }
        };
    limb(
        node(R_SHOULDER),
        node(R_ELBOW),
        (55.0, 45.0),
        look.shirt,
        out,
    );
    limb(node(R_ELBOW), node(R_WRIST), (40.0, 32.0), look.skin, out);
    if let Some(wrist) = node(R_WRIST) {
        out.push(Shape {
            kind: Kind::Ellipsoid,
            centre: wrist,
            half: [42.0, 36.0, 42.0],
            colour: look.skin,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenes::{DEMO_SEED, demo_scene, scene};

    fn pixel(img: &[u8], cam: &Camera, col: usize, row: usize) -> [f32; 3] {
        let i = 3 * (row * cam.width + col);
        std::array::from_fn(|c| img[i + c] as f32 / 255.0)
    }

    #[test]
    fn frames_are_deterministic_and_differ_by_seed_and_frame() {
        let cam = Camera::TRAINING;
        let s = scene(3);
        let a = cam.render(3, &s.motion, 45);
        assert_eq!(a.len(), 3 * 120 * 160);
        assert_eq!(a, cam.render(3, &s.motion, 45));
        assert_ne!(a, cam.render(3, &s.motion, 75));
        assert_ne!(a, cam.render(4, &s.motion, 45));
    }

    #[test]
    fn objects_show_in_their_colours_where_they_project() {
        // Every present object's centroid pixel takes its colour's hue unless something
        // nearer covers it; most must be visible in the first frame, with no noise to blur it.
        let cam = Camera::PAPER;
        let mut visible = 0;
        let mut present = 0;
        for seed in 0..12u64 {
            let s = scene(seed);
            let img = cam.render(seed, &s.motion, 0);
            let t = s.motion.shape()[2];
            for n in BOWL..=HARDDRIVE {
                let p: [f32; 3] = std::array::from_fn(|c| s.motion.data()[c * t * NODES + n]);
                if p[2] == 0.0 {
                    continue;
                }
                present += 1;
                let (x, y) = cam.project(p);
                assert!(
                    (0.0..640.0).contains(&x) && (0.0..480.0).contains(&y),
                    "scene {seed}: object {n} projects off screen at ({x}, {y})"
                );
                let got = pixel(&img, &cam, x as usize, y as usize);
                let want = object_shape(n).2;
                // Shading scales a colour; compare chromaticity.
                let chroma = |c: [f32; 3]| {
                    let s = c[0] + c[1] + c[2] + 1e-6;
                    c.map(|x| x / s)
                };
                let (g, w) = (chroma(got), chroma(want));
                if (0..3).all(|c| (g[c] - w[c]).abs() < 0.06) {
                    visible += 1;
                }
            }
        }
        assert!(present >= 24, "only {present} objects in 12 scenes");
        assert!(
            visible * 10 >= present * 8,
            "{visible} of {present} object centroids show their colour"
        );
    }

    #[test]
    fn the_hand_follows_the_wrist() {
        // Where the wrist projects while it pours (lifted clear of the table and the board),
        // the picture is skin-coloured, and the hand moves across the picture as the wrist does.
        let cam = Camera::PAPER;
        let s = demo_scene();
        let t = s.motion.shape()[2];
        let wrist = |f: usize| -> [f32; 3] {
            std::array::from_fn(|c| s.motion.data()[(c * t + f) * NODES + R_WRIST])
        };
        let look = Look::of(DEMO_SEED);
        let labels = s.labels.as_ref().unwrap();
        let pour = labels.iter().position(|&l| l == 6).unwrap() + 20;
        let img = cam.render(DEMO_SEED, &s.motion, pour);
        let (x, y) = cam.project(wrist(pour));
        let got = pixel(&img, &cam, x as usize, y as usize);
        let lit = look.skin.map(|c| c * (look.ambient + look.light_gain));
        for c in 0..3 {
            assert!(
                got[c] <= lit[c] + 0.1 && got[c] + 0.1 >= look.skin[c] * look.ambient,
                "wrist pixel {got:?} is not the skin {:?}",
                look.skin
            );
        }
        let later = (0..t).max_by(|&a, &b| {
            let d = |f| (cam.project(wrist(f)).0 - x).abs();
            d(a).total_cmp(&d(b))
        });
        let moved = cam.project(wrist(later.unwrap())).0 - x;
        assert!(moved.abs() > 20.0, "the wrist moves {moved} pixels");
    }

    #[test]
    fn missing_detections_are_not_drawn() {
        // A node zeroed (a removed detection) sits at the camera; it must not fill the picture.
        let cam = Camera::TRAINING;
        let s = scene(5);
        let mut m = s.motion.data().to_vec();
        let t = s.motion.shape()[2];
        for n in 0..NODES {
            for c in 0..3 {
                m[(c * t) * NODES + n] = 0.0;
            }
        }
        let blank = HostTensor::new(s.motion.shape().to_vec(), m);
        let img = cam.render(5, &blank, 0);
        // Only the wall and the table remain: the table's rows are below the wall's.
        let look = Look::of(5);
        let top = pixel(&img, &cam, 80, 2);
        for c in 0..3 {
            assert!(
                (top[c] - look.wall_top[c]).abs() < 0.12,
                "{top:?} vs {:?}",
                look.wall_top
            );
        }
    }

    #[test]
    fn sampled_frames_are_the_one_fps_picks() {
        let cam = Camera {
            height: 24,
            width: 32,
        };
        let s = scene(7);
        let t = s.motion.shape()[2];
        let all = cam.sampled(7, &s.motion);
        let ti = sampled_frames(t).len();
        assert_eq!(all.shape(), &[1, 3, ti, 24, 32]);
        let second = cam.render(7, &s.motion, 45);
        let plane = 24 * 32;
        for i in [0, 100, plane - 1] {
            for c in 0..3 {
                let want = second[3 * i + c] as f32 / 255.0;
                assert_eq!(all.data()[(c * ti + 1) * plane + i], want);
            }
        }
    }
}
