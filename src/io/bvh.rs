//! BVH motion capture (Biovision Hierarchy: CMU's, MocapBank's and most capture tools'
//! export): the joint hierarchy with its offsets and channels, then one row of channel
//! values per frame. [`read_bvh`] turns a file into the motion of a [`Layout`]: joint
//! positions by forward kinematics, resampled to the model's frame rate, each node taking
//! the joint the layout names for it ([`crate::layout::MotionCapture`]).
//!
//! Conventions, as BVH files mean them: Y is up; a joint's local transform is a translation
//! by its `OFFSET` plus its position channels, then its rotation channels applied in the
//! order listed (`Zrotation Xrotation Yrotation` is Rz * Rx * Ry acting on column vectors),
//! in degrees. An `End Site` is a joint named `<parent>_end` with no channels.

use std::path::Path;

use mmgcn_reference::HostTensor;

use crate::error::{Error, Result};
use crate::layout::{Layout, MAX_FPS};

/// The most joints a file may declare: skeletons have tens to a few hundred, and the work
/// per frame grows with them.
pub const MAX_JOINTS: usize = 4096;

/// The most values a resampled recording may hold (frames x nodes x channels): 2^27, 512 MiB
/// of f32, so that a tiny frame time or a high `--fps` cannot ask for more memory than a
/// recording needs.
pub const MAX_VALUES: usize = 1 << 27;

/// One channel of a joint: a translation or a rotation about axis 0 (X), 1 (Y) or 2 (Z).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Channel {
    Position(usize),
    Rotation(usize),
}

#[derive(Clone, Debug)]
struct Joint {
    name: String,
    parent: Option<usize>,
    offset: [f64; 3],
    channels: Vec<Channel>,
    /// Index of its first channel in a frame's row.
    first: usize,
}

/// A parsed BVH file: its joints (parents before children) and its frames' channel values.
#[derive(Clone, Debug)]
pub struct Bvh {
    joints: Vec<Joint>,
    frame_time: f64,
    frames: usize,
    /// frames x channels, row by row.
    values: Vec<f64>,
}

/// A rigid transform: rotation (row-major 3x3) and translation.
#[derive(Clone, Copy)]
struct Rigid {
    r: [[f64; 3]; 3],
    t: [f64; 3],
}

impl Rigid {
    const IDENTITY: Self = Self {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [0.0; 3],
    };

    /// self * other: `other` applied first.
    fn then(&self, other: &Rigid) -> Rigid {
        let mut r = [[0.0; 3]; 3];
        let mut t = self.t;
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| self.r[i][k] * other.r[k][j]).sum();
                t[i] += self.r[i][j] * other.t[j];
            }
        }
        Rigid { r, t }
    }

    /// A rotation by `degrees` about axis 0, 1 or 2.
    fn rotation(axis: usize, degrees: f64) -> Rigid {
        let (s, c) = degrees.to_radians().sin_cos();
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        let mut m = Self::IDENTITY;
        m.r[a][a] = c;
        m.r[a][b] = -s;
        m.r[b][a] = s;
        m.r[b][b] = c;
        m
    }
}

fn invalid(origin: &str, message: impl Into<String>) -> Error {
    Error::Invalid {
        what: origin.to_string(),
        message: message.into(),
    }
}

/// Whitespace-separated words with their line numbers, for messages.
struct Words<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    current: std::str::SplitWhitespace<'a>,
    line: usize,
    origin: &'a str,
}

impl<'a> Words<'a> {
    fn new(text: &'a str, origin: &'a str) -> Self {
        Self {
            lines: text.lines().enumerate(),
            current: "".split_whitespace(),
            line: 0,
            origin,
        }
    }

    fn next(&mut self) -> Option<&'a str> {
        loop {
            if let Some(w) = self.current.next() {
                return Some(w);
            }
            let (i, line) = self.lines.next()?;
            self.line = i + 1;
            self.current = line.split_whitespace();
        }
    }

    fn error(&self, message: impl Into<String>) -> Error {
        invalid(
            self.origin,
            format!("line {}: {}", self.line, message.into()),
        )
    }

    /// The next word, or an error saying what was `expected` there.
    fn word(&mut self, expected: &str) -> Result<&'a str> {
        self.next()
            .ok_or_else(|| invalid(self.origin, format!("ends where {expected} was expected")))
    }

    fn keyword(&mut self, keyword: &str) -> Result<()> {
        match self.word(&format!("`{keyword}`"))? {
            w if w == keyword => Ok(()),
            w => Err(self.error(format!("expected `{keyword}`, found `{w}`"))),
        }
    }

    fn number(&mut self, what: &str) -> Result<f64> {
        let w = self.word(what)?;
        w.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| self.error(format!("{what}: `{w}` is not a finite number")))
    }

    fn count(&mut self, what: &str) -> Result<usize> {
        let w = self.word(what)?;
        w.parse::<usize>()
            .map_err(|_| self.error(format!("{what}: `{w}` is not a whole number")))
    }
}

impl Bvh {
    /// Reads a BVH file.
    pub fn open(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let origin = path.display().to_string();
        let text = std::str::from_utf8(&bytes)
            .map_err(|e| invalid(&origin, format!("not a text file ({e})")))?;
        Self::parse(text, &origin)
    }

    /// Parses a BVH document; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let mut words = Words::new(text, origin);
        words.keyword("HIERARCHY")?;
        let joints = hierarchy(&mut words)?;
        let (frames, frame_time) = motion_header(&mut words)?;
        let channels: usize = joints.iter().map(|j| j.channels.len()).sum();
        if channels == 0 {
            return Err(invalid(
                origin,
                "no joint has CHANNELS: there is no motion to read",
            ));
        }
        // Grown as values arrive, never sized from the header's frame count.
        let mut values = Vec::new();
        while let Some(w) = words.next() {
            let x = w.parse::<f64>().ok().filter(|x| x.is_finite());
            let x = x.ok_or_else(|| {
                words.error(format!(
                    "frame {}: `{w}` is not a finite number",
                    values.len() / channels
                ))
            })?;
            values.push(x);
        }
        // Some exporters count one frame fewer than they write (assimp's Boxing_Toes.bvh does):
        // one whole row more than `Frames:` says is read as a frame, not dropped.
        let whole = values.len() / channels;
        let frames = if values.len() % channels == 0 && whole == frames.saturating_add(1) {
            whole
        } else {
            frames
        };
        if values.len() % channels != 0 || whole != frames {
            return Err(invalid(
                origin,
                format!(
                    "`Frames: {frames}` with {channels} channels needs {} values; the file has {} \
                     ({whole} whole frames)",
                    frames as u128 * channels as u128,
                    values.len(),
                ),
            ));
        }
        Ok(Self {
            joints,
            frame_time,
            frames,
            values,
        })
    }

    /// Joint names, parents before children (`End Site`s as `<parent>_end`).
    pub fn joint_names(&self) -> impl Iterator<Item = &str> {
        self.joints.iter().map(|j| j.name.as_str())
    }

    /// Seconds between frames, as the file says.
    pub fn frame_time(&self) -> f64 {
        self.frame_time
    }

    pub fn num_frames(&self) -> usize {
        self.frames
    }

    /// The index of the joint named `name`: exactly, else ignoring case.
    pub fn joint(&self, name: &str) -> Option<usize> {
        let names = || self.joints.iter().map(|j| j.name.as_str());
        names()
            .position(|n| n == name)
            .or_else(|| names().position(|n| n.eq_ignore_ascii_case(name)))
    }

    /// The world positions of joints `which` in frame `frame`, or in the rest pose (every
    /// channel zero) for `None`.
    pub fn positions(&self, frame: Option<usize>, which: &[usize]) -> Vec<[f64; 3]> {
        self.pose(frame, &self.ancestors(which), which)
    }

    /// [`Bvh::positions`] with the joints they depend on (`needed`, from
    /// [`Bvh::ancestors`]) worked out once for every frame.
    fn pose(&self, frame: Option<usize>, needed: &[bool], which: &[usize]) -> Vec<[f64; 3]> {
        let row = frame.map(|f| &self.values[f * self.row_len()..(f + 1) * self.row_len()]);
        let mut world = vec![Rigid::IDENTITY; self.joints.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            if !needed[j] {
                continue;
            }
            let local = self.local(joint, row);
            world[j] = match joint.parent {
                Some(p) => world[p].then(&local),
                None => local,
            };
        }
        which.iter().map(|&j| world[j].t).collect()
    }

    fn row_len(&self) -> usize {
        self.values.len() / self.frames
    }

    /// Which joints the positions of `which` depend on: they and their ancestors.
    fn ancestors(&self, which: &[usize]) -> Vec<bool> {
        let mut needed = vec![false; self.joints.len()];
        for &j in which {
            let mut at = Some(j);
            while let Some(j) = at.filter(|&j| !needed[j]) {
                needed[j] = true;
                at = self.joints[j].parent;
            }
        }
        needed
    }

    /// A joint's transform from its parent's frame: offset plus position channels, then its
    /// rotations in the order listed.
    fn local(&self, joint: &Joint, row: Option<&[f64]>) -> Rigid {
        let mut m = Rigid::IDENTITY;
        m.t = joint.offset;
        let Some(row) = row else {
            return m;
        };
        for (k, ch) in joint.channels.iter().enumerate() {
            let x = row[joint.first + k];
            match *ch {
                Channel::Position(axis) => m.t[axis] += x,
                Channel::Rotation(axis) => m = m.then(&Rigid::rotation(axis, x)),
            }
        }
        m
    }
}

/// Joints from `ROOT` to the `MOTION` keyword, parents before children. Iterative (a stack
/// of open joints), so deep nesting cannot exhaust the call stack.
fn hierarchy(words: &mut Words<'_>) -> Result<Vec<Joint>> {
    let mut joints: Vec<Joint> = Vec::new();
    let mut open: Vec<usize> = Vec::new();
    let mut channels = 0;
    loop {
        let w = words.word("`ROOT`, `JOINT`, `End Site`, `}` or `MOTION`")?;
        match w {
            "ROOT" | "JOINT" | "End" => {
                if (w == "ROOT") != open.is_empty() {
                    return Err(words.error(if w == "ROOT" {
                        "`ROOT` inside another joint".to_string()
                    } else {
                        format!("`{w}` outside any joint: the hierarchy starts with `ROOT`")
                    }));
                }
                let name = if w == "End" {
                    words.keyword("Site")?;
                    format!("{}_end", joints[*open.last().unwrap()].name)
                } else {
                    words.word("a joint name")?.to_string()
                };
                words.keyword("{")?;
                if joints.len() == MAX_JOINTS {
                    return Err(words.error(format!("more than {MAX_JOINTS} joints")));
                }
                joints.push(Joint {
                    name,
                    parent: open.last().copied(),
                    offset: [0.0; 3],
                    channels: Vec::new(),
                    first: channels,
                });
                open.push(joints.len() - 1);
            }
            "OFFSET" => {
                let j = *open
                    .last()
                    .ok_or_else(|| words.error("`OFFSET` outside any joint"))?;
                for a in 0..3 {
                    joints[j].offset[a] = words.number("an OFFSET value")?;
                }
            }
            "CHANNELS" => {
                let j = *open
                    .last()
                    .ok_or_else(|| words.error("`CHANNELS` outside any joint"))?;
                let list = channel_list(words)?;
                let joint = &mut joints[j];
                if !joint.channels.is_empty() {
                    return Err(
                        words.error(format!("joint `{}` has a second CHANNELS line", joint.name))
                    );
                }
                joint.first = channels;
                channels += list.len();
                joint.channels = list;
            }
            "}" => {
                open.pop()
                    .ok_or_else(|| words.error("`}` closes no joint"))?;
            }
            "MOTION" if open.is_empty() && !joints.is_empty() => return Ok(joints),
            "MOTION" if joints.is_empty() => {
                return Err(words.error("`MOTION` before any joint"));
            }
            "MOTION" => {
                return Err(words.error(format!(
                    "`MOTION` inside joint `{}`: a `}}` is missing",
                    joints[*open.last().unwrap()].name
                )));
            }
            other => {
                return Err(words.error(format!(
                    "expected `ROOT`, `JOINT`, `End Site`, `OFFSET`, `CHANNELS`, `}}` or \
                     `MOTION`; found `{other}`"
                )));
            }
        }
    }
}

/// `CHANNELS n name...`: at most one of each of the six channel kinds.
fn channel_list(words: &mut Words<'_>) -> Result<Vec<Channel>> {
    let n = words.count("a channel count")?;
    if n > 6 {
        return Err(words.error(format!(
            "{n} channels: a joint has at most 6 (X/Y/Z position and rotation)"
        )));
    }
    let mut list = Vec::with_capacity(n);
    for _ in 0..n {
        let w = words.word("a channel name")?;
        let axis = match w.as_bytes().first() {
            Some(b'X' | b'x') => 0,
            Some(b'Y' | b'y') => 1,
            Some(b'Z' | b'z') => 2,
            _ => usize::MAX,
        };
        let ch = match w.get(1..).map(str::to_ascii_lowercase).as_deref() {
            Some("position") if axis < 3 => Channel::Position(axis),
            Some("rotation") if axis < 3 => Channel::Rotation(axis),
            _ => {
                return Err(words.error(format!(
                    "`{w}` is not a channel (Xposition, Yposition, Zposition, Xrotation, \
                     Yrotation or Zrotation)"
                )));
            }
        };
        if list.contains(&ch) {
            return Err(words.error(format!("channel `{w}` appears twice")));
        }
        list.push(ch);
    }
    Ok(list)
}

/// `Frames: n` and `Frame Time: seconds` after `MOTION`.
fn motion_header(words: &mut Words<'_>) -> Result<(usize, f64)> {
    words.keyword("Frames:")?;
    let frames = words.count("the frame count")?;
    if frames == 0 {
        return Err(words.error("`Frames: 0`: a recording needs at least one frame"));
    }
    words.keyword("Frame")?;
    words.keyword("Time:")?;
    let frame_time = words.number("the frame time")?;
    if frame_time <= 0.0 {
        return Err(words.error(format!(
            "`Frame Time: {frame_time}`: seconds per frame must be above 0"
        )));
    }
    Ok((frames, frame_time))
}

/// Reads a BVH recording as the motion (1, C, T, V, 1) of `layout` (3-D): each node the position of the
/// joint the layout names for it, resampled to `fps` (else the layout's
/// `motion_capture.fps`, else the file's own rate), scaled and recentred as the layout says.
/// A file whose joints do not cover the layout is refused, naming every missing one.
pub fn read_bvh(path: &Path, layout: &Layout, fps: Option<f64>) -> Result<HostTensor> {
    let origin = path.display().to_string();
    if layout.coordinates() != 3 {
        return Err(invalid(
            &origin,
            format!(
                "motion capture gives 3-D positions, but the layout `{}` takes {}-D input",
                layout.name(),
                layout.coordinates()
            ),
        ));
    }
    let bvh = Bvh::open(path)?;
    let nodes = node_joints(&bvh, layout, &origin)?;
    let mc = layout.motion_capture();
    let own = 1.0 / bvh.frame_time;
    let fps = fps.or(mc.fps).unwrap_or(own);
    if !(fps.is_finite() && fps > 0.0 && fps <= MAX_FPS) {
        return Err(invalid(
            &origin,
            format!(
                "resampling to {fps} fps: expected a rate in (0, {MAX_FPS}] (the file's own is \
                 {own} fps; `--fps` or the layout's `motion_capture.fps` sets one)"
            ),
        ));
    }
    let times = frame_times(&bvh, fps, layout, &origin)?;
    let scale = match mc.height {
        Some(h) => h / rest_height(&bvh, &nodes, &origin)?,
        None => 1.0,
    };
    let shift = if mc.recentre {
        let root = bvh.positions(Some(0), &[0])[0];
        [root[0], 0.0, root[2]]
    } else {
        [0.0; 3]
    };
    let (t, v, c) = (times.len(), nodes.len(), layout.channels());
    let needed = bvh.ancestors(&nodes);
    let mut data = vec![1f32; c * t * v]; // a confidence channel, if any, stays 1
    for (f, &s) in times.iter().enumerate() {
        for (n, p) in interpolated(&bvh, s, &nodes, &needed).iter().enumerate() {
            for a in 0..3 {
                data[(a * t + f) * v + n] = ((p[a] - shift[a]) * scale) as f32;
            }
        }
    }
    Ok(HostTensor::new([1, c, t, v, 1], data))
}

/// Each node's joint: the first of the layout's names for it that the file has.
fn node_joints(bvh: &Bvh, layout: &Layout, origin: &str) -> Result<Vec<usize>> {
    let mut missing = Vec::new();
    let mut joints = Vec::new();
    for (n, node) in layout.nodes().iter().enumerate() {
        let names = layout.joint_names(n);
        match names.iter().find_map(|name| bvh.joint(name)) {
            Some(j) => joints.push(j),
            None if names == [node.as_str()] => missing.push(format!("`{node}`")),
            None => missing.push(format!("`{node}` (tried {})", names.join(", "))),
        }
    }
    if missing.is_empty() {
        return Ok(joints);
    }
    let have: Vec<&str> = bvh.joint_names().collect();
    Err(invalid(
        origin,
        format!(
            "its joints do not cover the layout `{}`: no joint for {} of its nodes: {}. The file's \
             {} joints: {}. A layout names the joint each node takes in `motion_capture.joints` \
             (docs/layouts.md)",
            layout.name(),
            missing.len(),
            missing.join(", "),
            have.len(),
            have.join(", ")
        ),
    ))
}

/// The source frame (fractional) of each output frame at `fps`, over the recording.
fn frame_times(bvh: &Bvh, fps: f64, layout: &Layout, origin: &str) -> Result<Vec<f64>> {
    let duration = (bvh.num_frames() - 1) as f64 * bvh.frame_time();
    let count = (duration * fps + 1e-9).floor() + 1.0;
    let per_frame = (layout.num_nodes() * layout.channels()) as f64;
    if count * per_frame > MAX_VALUES as f64 {
        return Err(invalid(
            origin,
            format!(
                "{:.0} s at {fps} fps is {count:.0} frames of {} nodes: more than {MAX_VALUES} \
                 values",
                duration,
                layout.num_nodes()
            ),
        ));
    }
    let step = 1.0 / (fps * bvh.frame_time());
    let last = (bvh.num_frames() - 1) as f64;
    Ok((0..count as usize)
        .map(|k| (k as f64 * step).min(last))
        .collect())
}

/// The positions of `nodes` at fractional source frame `s`, linear between its two frames.
fn interpolated(bvh: &Bvh, s: f64, nodes: &[usize], needed: &[bool]) -> Vec<[f64; 3]> {
    let lo = s.floor() as usize;
    let w = s - lo as f64;
    let a = bvh.pose(Some(lo), needed, nodes);
    if w < 1e-9 || lo + 1 >= bvh.num_frames() {
        return a;
    }
    let b = bvh.pose(Some(lo + 1), needed, nodes);
    a.iter()
        .zip(&b)
        .map(|(p, q)| std::array::from_fn(|i| p[i] + w * (q[i] - p[i])))
        .collect()
}

/// The vertical (Y) extent of `nodes` in the rest pose.
fn rest_height(bvh: &Bvh, nodes: &[usize], origin: &str) -> Result<f64> {
    let ys = bvh.positions(None, nodes).into_iter().map(|p| p[1]);
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
        (lo.min(y), hi.max(y))
    });
    let height = hi - lo;
    if height.is_finite() && height > 0.0 {
        Ok(height)
    } else {
        Err(invalid(
            origin,
            "the layout scales recordings to a `motion_capture.height`, but in this file's rest \
             pose its nodes have no vertical extent",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = "HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT shoulder
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT elbow
    {
      OFFSET 5 0 0
      CHANNELS 1 Zrotation
      End Site
      {
        OFFSET 4 0 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0 90
";

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn forward_kinematics_by_hand() {
        let bvh = Bvh::parse(ARM, "arm").unwrap();
        assert_eq!(bvh.num_frames(), 2);
        // One whole row more than `Frames:` says is a frame (an exporter's off-by-one).
        let extra = ARM.replace("Frames: 2", "Frames: 1");
        assert_eq!(Bvh::parse(&extra, "arm").unwrap().num_frames(), 2);
        let names: Vec<_> = bvh.joint_names().collect();
        assert_eq!(names, ["hips", "shoulder", "elbow", "elbow_end"]);
        let all = [0, 1, 2, 3];
        let rest = bvh.positions(None, &all);
        assert!(close(rest[3], [9.0, 10.0, 0.0]), "{rest:?}");
        // Frame 0: translated by (1, 2, 3), no rotation.
        let f0 = bvh.positions(Some(0), &all);
        assert!(close(f0[2], [6.0, 12.0, 3.0]), "{f0:?}");
        // Frame 1: the root turned 90 degrees about Z (x -> y, y -> -x), then the elbow 90
        // more: the shoulder at (-10, 0), the elbow 5 along the turned x (up), the end 4 along
        // x turned twice (-x).
        let f1 = bvh.positions(Some(1), &all);
        assert!(close(f1[1], [-10.0, 0.0, 0.0]), "{f1:?}");
        assert!(close(f1[2], [-10.0, 5.0, 0.0]), "{f1:?}");
        assert!(close(f1[3], [-14.0, 5.0, 0.0]), "{f1:?}");
    }

    #[test]
    fn rotation_order_is_the_order_listed() {
        // Z then X (Rz * Rx) differs from X then Z: a point on Y goes to different places.
        let zx = Rigid::rotation(2, 90.0).then(&Rigid::rotation(0, 90.0));
        let xz = Rigid::rotation(0, 90.0).then(&Rigid::rotation(2, 90.0));
        let y = Rigid {
            t: [0.0, 1.0, 0.0],
            ..Rigid::IDENTITY
        };
        // Rx takes Y to Z, which Rz keeps; Rz takes Y to -X, which Rx keeps.
        assert!(close(zx.then(&y).t, [0.0, 0.0, 1.0]));
        assert!(close(xz.then(&y).t, [-1.0, 0.0, 0.0]));
    }

    #[test]
    fn bad_files_say_where_and_what() {
        let cases = [
            ("ROOT a { }", "expected `HIERARCHY`"),
            ("HIERARCHY\nJOINT a {", "line 2: `JOINT` outside any joint"),
            (
                "HIERARCHY\nROOT a {\nOFFSET 0 x 0",
                "line 3: an OFFSET value: `x`",
            ),
            ("HIERARCHY\nROOT a {\nCHANNELS 7", "at most 6"),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 1 Wrotation",
                "`Wrotation` is not a channel",
            ),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 2 Xrotation Xrotation",
                "appears twice",
            ),
            ("HIERARCHY\nROOT a {\nMOTION", "a `}` is missing"),
            ("HIERARCHY\nROOT a {\n}\n}", "closes no joint"),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 0",
                "at least one frame",
            ),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1",
                "needs 2 values; the file has 1",
            ),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 2 Xrotation Yrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3 4 5",
                "needs 2 values; the file has 5",
            ),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\nFrame Time: -1\n1",
                "above 0",
            ),
            (
                "HIERARCHY\nROOT a {\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\nnan",
                "frame 0: `nan` is not a finite number",
            ),
            (
                "HIERARCHY\nROOT a {\n}\nMOTION\nFrames: 1\nFrame Time: 0.1",
                "no joint has CHANNELS",
            ),
        ];
        for (text, want) in cases {
            let e = Bvh::parse(text, "t.bvh").unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("t.bvh"), "{text:?}: {e}");
        }
    }

    #[test]
    fn deep_nesting_and_too_many_joints_are_errors_not_overflows() {
        let mut text = String::from("HIERARCHY\nROOT r {\n");
        for i in 0..MAX_JOINTS + 10 {
            text.push_str(&format!("JOINT j{i} {{\n"));
        }
        let e = Bvh::parse(&text, "deep").unwrap_err().to_string();
        assert!(e.contains(&format!("more than {MAX_JOINTS} joints")), "{e}");
    }
}
