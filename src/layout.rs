//! What a model's input and output are: its nodes (names, and the inward links that make the
//! [`Graph`]), how many coordinates each node carries (2-D or 3-D, with or without a
//! confidence), and the classes it scores. Built in: [`Layout::bimacs`] and [`Layout::ikea`]
//! (the authors' two) and [`Layout::humanoid`] (motion capture); any other from a small JSON file ([`Layout::from_json`], read in
//! [`crate::io::layout_json`]; schema in docs/layouts.md). Checkpoints written by `training/export.py` carry theirs in the
//! safetensors metadata under [`METADATA_KEY`]. A layout may also say how motion-capture
//! recordings map onto it ([`MotionCapture`], read by [`crate::io::bvh`]).

use std::collections::BTreeSet;
use std::path::Path;

use crate::error::{Error, Result};
use crate::graph::Graph;

/// The safetensors metadata key a checkpoint's layout (its JSON) is stored under.
pub const METADATA_KEY: &str = "mmgcn.layout";

/// The built-in layouts, by name.
pub const BUILTIN: [&str; 3] = ["bimacs", "ikea", "humanoid"];

/// A skeleton-and-objects layout: nodes, links, coordinates and classes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    name: String,
    graph: Graph,
    nodes: Vec<String>,
    coordinates: usize,
    confidence: bool,
    classes: Vec<String>,
    motion_capture: MotionCapture,
}

/// How motion-capture recordings (BVH) become a layout's input: which joint each node takes,
/// the frame rate and the scale the model was trained at. The default maps each node to the
/// joint of its own name and keeps the file's rate, units and placement.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MotionCapture {
    /// The frame rate the model was trained at; recordings are resampled to it.
    pub fps: Option<f64>,
    /// The height the skeleton's rest pose is scaled to: the vertical (Y) extent of the
    /// layout's nodes with every joint angle zero, in the layout's units. It makes a model
    /// independent of a file's units (centimetres, inches) and of the performer's size.
    pub height: Option<f64>,
    /// Whether a recording is moved so that its root starts at X = Z = 0 (Y is up), where
    /// it may start anywhere in the capture volume.
    pub recentre: bool,
    /// Per node (by name), the joint names it may take, the first one a file has winning
    /// (exactly, else ignoring case); a node not listed takes the joint of its own name.
    pub joints: Vec<(String, Vec<String>)>,
}

// Every value is finite (checked by `Layout::with_motion_capture`), so equality is total.
impl Eq for MotionCapture {}

/// The highest frame rate a layout or `--fps` may ask recordings to be resampled to.
pub const MAX_FPS: f64 = 1000.0;

pub(crate) fn invalid(origin: &str, message: impl Into<String>) -> Error {
    Error::Invalid {
        what: format!("layout {origin}"),
        message: message.into(),
    }
}

/// An error of a layout's parts, said of the layout `origin`.
pub(crate) fn reorigin(origin: &str) -> impl FnOnce(Error) -> Error + '_ {
    move |e| match e {
        Error::Invalid { message, .. } => invalid(origin, message),
        other => other,
    }
}

impl Layout {
    /// A layout from its parts, checked: at least one node, one name per node, no duplicate
    /// node or class names, 2 or 3 coordinates, at least one class; the links as
    /// [`Graph::new`] checks them (inside the nodes, no self-loop, no duplicate).
    pub fn new(
        name: &str,
        nodes: Vec<String>,
        inward: Vec<(usize, usize)>,
        coordinates: usize,
        confidence: bool,
        classes: Vec<String>,
    ) -> Result<Self> {
        if name.trim().is_empty() {
            return Err(invalid("(unnamed)", "a layout needs a non-empty `name`"));
        }
        if !(2..=3).contains(&coordinates) {
            return Err(invalid(
                name,
                format!("`coordinates` must be 2 (x, y) or 3 (x, y, z); found {coordinates}"),
            ));
        }
        unique(name, "node", &nodes)?;
        if classes.is_empty() {
            return Err(invalid(
                name,
                "`classes` is empty: a layout needs at least one class",
            ));
        }
        unique(name, "class", &classes)?;
        let graph = Graph::new(nodes.len(), inward).map_err(reorigin(name))?;
        Ok(Self {
            name: name.to_string(),
            graph,
            nodes,
            coordinates,
            confidence,
            classes,
            motion_capture: MotionCapture::default(),
        })
    }

    /// The layout with how motion capture maps onto it, checked: `fps` in (0, 1000],
    /// `height` finite and above 0, every named node in the layout and named once, every node
    /// given at least one non-empty joint name.
    /// (`joints` is kept sorted by node name, as its JSON object is read.)
    pub fn with_motion_capture(mut self, mut mc: MotionCapture) -> Result<Self> {
        let origin = self.name.clone();
        if let Some(fps) = mc
            .fps
            .filter(|f| !(f.is_finite() && *f > 0.0 && *f <= MAX_FPS))
        {
            return Err(invalid(
                &origin,
                format!("`motion_capture.fps` must be in (0, {MAX_FPS}]; found {fps}"),
            ));
        }
        if let Some(h) = mc.height.filter(|h| !(h.is_finite() && *h > 0.0)) {
            return Err(invalid(
                &origin,
                format!("`motion_capture.height` must be a finite number above 0; found {h}"),
            ));
        }
        let mut seen = BTreeSet::new();
        for (node, names) in &mc.joints {
            if !self.nodes.contains(node) {
                return Err(invalid(
                    &origin,
                    format!("`motion_capture.joints` names `{node}`, which is not in `nodes`"),
                ));
            }
            if !seen.insert(node.as_str()) {
                return Err(invalid(
                    &origin,
                    format!("`motion_capture.joints` gives `{node}` twice"),
                ));
            }
            if names.is_empty() || names.iter().any(|n| n.trim().is_empty()) {
                return Err(invalid(
                    &origin,
                    format!("`motion_capture.joints.{node}` needs non-empty joint names"),
                ));
            }
        }
        mc.joints.sort_by(|a, b| a.0.cmp(&b.0));
        self.motion_capture = mc;
        Ok(self)
    }

    /// How motion-capture recordings map onto this layout.
    pub fn motion_capture(&self) -> &MotionCapture {
        &self.motion_capture
    }

    /// The joint names node `node` may take from a recording, in the order they are tried.
    pub fn joint_names(&self, node: usize) -> Vec<&str> {
        let name = self.nodes[node].as_str();
        match self.motion_capture.joints.iter().find(|(n, _)| n == name) {
            Some((_, names)) => names.iter().map(String::as_str).collect(),
            None => vec![name],
        }
    }

    /// The bimanual-actions layout of the authors' code (`graph/bimacs_partbdy.py`): 12 body
    /// joints linked as a skeleton and 14 unlinked objects, 3-D, 14 classes
    /// (`layouts/bimacs.json`).
    pub fn bimacs() -> Self {
        Self::from_json(include_str!("../layouts/bimacs.json"), "bimacs (built in)")
            .expect("the built-in layout is valid")
    }

    /// The IKEA ASM layout of the authors' code (`graph/ikea.py`): 13 body joints and 7
    /// furniture parts, each wrist linked to each part, 2-D pixel coordinates, 32 classes in
    /// the authors' order (`evaluate_ikea.py`) (`layouts/ikea.json`).
    pub fn ikea() -> Self {
        Self::from_json(include_str!("../layouts/ikea.json"), "ikea (built in)")
            .expect("the built-in layout is valid")
    }

    /// The DeepMimic humanoid of motion capture (`layouts/humanoid.json`): 15 joints (root,
    /// chest, neck, and each side's hip, knee, ankle, shoulder, elbow and wrist), 3-D, 13
    /// actions; recordings at 30 fps, scaled to a rest height of 1 and recentred, each node
    /// taking the joint of CMU's, MocapBank's or DeepMimic's name for it.
    pub fn humanoid() -> Self {
        Self::from_json(
            include_str!("../layouts/humanoid.json"),
            "humanoid (built in)",
        )
        .expect("the built-in layout is valid")
    }

    /// A built-in layout by name (see [`BUILTIN`]).
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "bimacs" => Some(Self::bimacs()),
            "ikea" => Some(Self::ikea()),
            "humanoid" => Some(Self::humanoid()),
            _ => None,
        }
    }

    /// A built-in name, or else the path of a layout JSON file: what `--graph` takes.
    pub fn parse(name_or_file: &str) -> Result<Self> {
        if let Some(l) = Self::builtin(name_or_file) {
            return Ok(l);
        }
        let path = Path::new(name_or_file);
        if !path.exists() {
            return Err(invalid(
                name_or_file,
                format!(
                    "not a built-in layout ({}) and no such file",
                    BUILTIN.join(", ")
                ),
            ));
        }
        Self::open(path)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    pub fn num_nodes(&self) -> usize {
        self.graph.num_nodes()
    }

    /// Node names, by index.
    pub fn nodes(&self) -> &[String] {
        &self.nodes
    }

    /// Coordinates per node: 2 or 3.
    pub fn coordinates(&self) -> usize {
        self.coordinates
    }

    /// Whether the model takes each node's confidence as one more input channel.
    pub fn confidence(&self) -> bool {
        self.confidence
    }

    /// Input channels of the model: the coordinates, and the confidence when it takes one.
    pub fn channels(&self) -> usize {
        self.coordinates + usize::from(self.confidence)
    }

    /// Class names, by label index.
    pub fn classes(&self) -> &[String] {
        &self.classes
    }

    pub fn num_classes(&self) -> usize {
        self.classes.len()
    }

    /// The name of class `label`, or `?` for a label outside the classes.
    pub fn class_name(&self, label: i64) -> &str {
        usize::try_from(label)
            .ok()
            .and_then(|i| self.classes.get(i))
            .map_or("?", String::as_str)
    }

    /// Names of the input channels: x, y (z) (confidence).
    pub fn channel_names(&self) -> Vec<&'static str> {
        let mut names = ["x", "y", "z"][..self.coordinates].to_vec();
        if self.confidence {
            names.push("confidence");
        }
        names
    }

    /// One line: name, nodes, links, input and classes.
    pub fn summary(&self) -> String {
        format!(
            "{}: {} nodes, {} links, {}-D{} input ({} channels), {} classes",
            self.name,
            self.num_nodes(),
            self.graph.inward().len(),
            self.coordinates,
            if self.confidence { " + confidence" } else { "" },
            self.channels(),
            self.num_classes()
        )
    }
}

fn unique(origin: &str, what: &str, names: &[String]) -> Result<()> {
    let mut seen = BTreeSet::new();
    if let Some(dup) = names.iter().find(|n| !seen.insert(n.as_str())) {
        return Err(invalid(
            origin,
            format!("the {what} name `{dup}` appears twice"),
        ));
    }
    if let Some(i) = names.iter().position(|n| n.trim().is_empty()) {
        return Err(invalid(origin, format!("{what} {i} has an empty name")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_match_the_authors_graphs() {
        let b = Layout::bimacs();
        assert_eq!((b.num_nodes(), b.channels(), b.num_classes()), (26, 3, 14));
        // Exactly the links of the authors' graph/bimacs_partbdy.py (0 Nose, 1 Neck,
        // 2 RShoulder, 3 RElbow, 4 RWrist, 5 MidHip, 6 RHip, 7 LHip, 8 REye, 9 LEye, 10 REar,
        // 11 LEar); the 14 objects are unlinked.
        let links = [
            (4, 3),
            (3, 2),
            (2, 1),
            (0, 1),
            (5, 1),
            (6, 5),
            (7, 5),
            (10, 8),
            (8, 0),
            (11, 9),
            (9, 0),
        ];
        assert_eq!(b.graph().inward(), &links[..]);
        let i = Layout::ikea();
        assert_eq!((i.num_nodes(), i.channels(), i.num_classes()), (20, 2, 32));
        // Exactly the links of the authors' graph/ikea.py: 14 body links, then each of the
        // two wrists (9, 10) to each of the 7 parts (13..=19).
        let mut links = vec![
            (0, 1),
            (0, 2),
            (1, 3),
            (2, 4),
            (0, 5),
            (0, 6),
            (5, 6),
            (5, 7),
            (6, 8),
            (7, 9),
            (8, 10),
            (5, 11),
            (6, 12),
            (11, 12),
        ];
        for wrist in [9, 10] {
            links.extend((13..20).map(|part| (wrist, part)));
        }
        assert_eq!(i.graph().inward(), &links[..]);
        assert_eq!(i.nodes()[13], "table_top");
        assert_eq!(i.class_name(31), "other");
        assert_eq!(i.class_name(32), "?");
    }

    #[test]
    fn json_round_trip_and_names_as_link_ends() {
        for l in [Layout::bimacs(), Layout::ikea()] {
            assert_eq!(Layout::from_json(&l.to_json(), "test").unwrap(), l);
        }
        let l = Layout::from_json(
            r#"{"name": "arm", "nodes": ["shoulder", "elbow", "wrist", "cup"],
                "inward": [["wrist", "elbow"], [1, 0]], "coordinates": 3,
                "confidence": true, "classes": ["rest", "reach"]}"#,
            "test",
        )
        .unwrap();
        assert_eq!(l.graph().inward(), &[(2, 1), (1, 0)]);
        assert_eq!(l.channels(), 4);
        assert_eq!(l.channel_names(), ["x", "y", "z", "confidence"]);
    }

    #[test]
    fn bad_layouts_name_what_is_wrong() {
        let bad = |body: &str, want: &str| {
            let text = format!(r#"{{"name": "t", {body}}}"#);
            let e = Layout::from_json(&text, "t.json").unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("t.json"), "{body}: {e}");
        };
        let tail = r#""coordinates": 2, "classes": ["a"]"#;
        let two = r#""nodes": ["a", "b"], "inward":"#;
        let cases = [
            (format!("{two} [[0, 2]], {tail}"), "outside 0..2"),
            (format!("{two} [[1, 1]], {tail}"), "self-loop"),
            (format!("{two} [[1, 0], [1, 0]], {tail}"), "twice"),
            (format!("{two} [[1, 0], [0, 1]], {tail}"), "twice"),
            (format!(r#""nodes": [], {tail}"#), "at least one node"),
            (
                format!(r#""nodes": ["a", "a"], {tail}"#),
                "`a` appears twice",
            ),
            (
                format!(r#""nodes": ["a"], "inward": [["a", "z"]], {tail}"#),
                "`z`",
            ),
            (
                r#""nodes": ["a"], "coordinates": 4, "classes": ["a"]"#.into(),
                "2 (x, y) or 3",
            ),
            (
                r#""nodes": ["a"], "coordinates": 2, "classes": []"#.into(),
                "at least one class",
            ),
            (
                r#""nodes": ["a"], "coordinates": 2, "classes": ["a"], "extra": 1"#.into(),
                "`extra`",
            ),
        ];
        for (body, want) in &cases {
            bad(body, want);
        }
        let e = Layout::from_json("[1", "t.json").unwrap_err().to_string();
        assert!(e.contains("not valid JSON"), "{e}");
    }

    #[test]
    fn parse_takes_names_and_files() {
        assert_eq!(Layout::parse("ikea").unwrap(), Layout::ikea());
        let e = Layout::parse("no-such-layout").unwrap_err().to_string();
        assert!(
            e.contains("bimacs, ikea") && e.contains("no such file"),
            "{e}"
        );
        let example = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/layouts/mediapipe_pose_objects.json"
        );
        let l = Layout::parse(example).unwrap();
        assert_eq!(l.num_nodes(), 33 + 3);
    }
}
