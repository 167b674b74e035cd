//! Layout JSON files (schema in docs/layouts.md), and the layout a checkpoint carries in its
//! metadata.

use std::path::Path;

use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::io::safetensors::WeightFile;
use crate::layout::{Layout, METADATA_KEY, MotionCapture, invalid, reorigin};

impl Layout {
    /// Reads a layout JSON file.
    pub fn open(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// A layout from its JSON: `name`, `nodes` (names), `inward` ([child, parent] pairs, by
    /// index or by node name), `coordinates` (2 or 3), optional `confidence` (false), and
    /// `classes` (names, by label index), and optional `motion_capture` (`fps`, `height`,
    /// `recentre`, `joints`: [`MotionCapture`]). `origin` names the text in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let v: Value = serde_json::from_str(text)
            .map_err(|e| invalid(origin, format!("not valid JSON: {e}")))?;
        let obj = v
            .as_object()
            .ok_or_else(|| invalid(origin, "expected a JSON object"))?;
        if let Some(k) = obj.keys().find(|k| !FIELDS.contains(&k.as_str())) {
            return Err(invalid(
                origin,
                format!("unknown field `{k}`; the fields are {}", FIELDS.join(", ")),
            ));
        }
        let name = obj
            .get("name")
            .and_then(Value::as_str)
            .ok_or_else(|| invalid(origin, "no `name` string"))?;
        let nodes = string_list(origin, obj.get("nodes"), "nodes")?;
        let inward = links(origin, obj.get("inward"), &nodes)?;
        let coordinates = obj
            .get("coordinates")
            .and_then(Value::as_u64)
            .ok_or_else(|| invalid(origin, "no `coordinates` (2 or 3)"))?;
        let confidence = match obj.get("confidence") {
            None => false,
            Some(c) => c.as_bool().ok_or_else(|| {
                invalid(
                    origin,
                    format!("`confidence` must be true or false; found {c}"),
                )
            })?,
        };
        let classes = string_list(origin, obj.get("classes"), "classes")?;
        let motion_capture = match obj.get("motion_capture") {
            None => MotionCapture::default(),
            Some(v) => motion_capture(origin, v)?,
        };
        Self::new(
            name,
            nodes,
            inward,
            coordinates as usize,
            confidence,
            classes,
        )
        .and_then(|l| l.with_motion_capture(motion_capture))
        .map_err(reorigin(origin))
    }

    /// The layout as the JSON [`Layout::from_json`] reads (links by index).
    pub fn to_json(&self) -> String {
        let inward: Vec<[usize; 2]> = self.graph().inward().iter().map(|&(i, j)| [i, j]).collect();
        let mut v = json!({
            "name": self.name(),
            "nodes": self.nodes(),
            "inward": inward,
            "coordinates": self.coordinates(),
            "confidence": self.confidence(),
            "classes": self.classes(),
        });
        // Only where it says something, so that a layout without it reads as before.
        if *self.motion_capture() != MotionCapture::default() {
            v["motion_capture"] = motion_capture_json(self.motion_capture());
        }
        v.to_string()
    }

    /// The layout a checkpoint carries in its metadata, if it carries one.
    pub fn of_checkpoint(file: &WeightFile) -> Result<Option<Self>> {
        file.metadata()
            .get(METADATA_KEY)
            .map(|text| Self::from_json(text, &format!("in {} ({METADATA_KEY})", file.origin())))
            .transpose()
    }

    /// The layout to load `file` with: the one it carries; else `supplied`; else bimacs (the
    /// authors' checkpoints carry none). Both carried and supplied must agree.
    pub fn for_checkpoint(file: &WeightFile, supplied: Option<&Layout>) -> Result<Self> {
        match (Self::of_checkpoint(file)?, supplied) {
            (Some(own), Some(given)) if own != *given => Err(Error::Invalid {
                what: file.origin().to_string(),
                message: format!(
                    "carries the layout `{}` ({} nodes, {}-D, {} classes), but `{}` ({} nodes, \
                     {}-D, {} classes) was given; leave the layout out to use the checkpoint's",
                    own.name(),
                    own.num_nodes(),
                    own.coordinates(),
                    own.num_classes(),
                    given.name(),
                    given.num_nodes(),
                    given.coordinates(),
                    given.num_classes()
                ),
            }),
            (Some(own), _) => Ok(own),
            (None, Some(given)) => Ok(given.clone()),
            (None, None) => Ok(Self::bimacs()),
        }
    }
}

const FIELDS: [&str; 7] = [
    "name",
    "nodes",
    "inward",
    "coordinates",
    "confidence",
    "classes",
    "motion_capture",
];

const MOTION_CAPTURE_FIELDS: [&str; 4] = ["fps", "height", "recentre", "joints"];

/// `motion_capture`: `fps` and `height` numbers, `recentre` a bool, `joints` an object of
/// node name to a joint name or a list of them (checked further by
/// [`Layout::with_motion_capture`]).
fn motion_capture(origin: &str, v: &Value) -> Result<MotionCapture> {
    let obj = v.as_object().ok_or_else(|| {
        invalid(
            origin,
            format!("`motion_capture` must be an object; found {v}"),
        )
    })?;
    if let Some(k) = obj
        .keys()
        .find(|k| !MOTION_CAPTURE_FIELDS.contains(&k.as_str()))
    {
        return Err(invalid(
            origin,
            format!(
                "unknown field `motion_capture.{k}`; its fields are {}",
                MOTION_CAPTURE_FIELDS.join(", ")
            ),
        ));
    }
    let number = |field: &str| -> Result<Option<f64>> {
        obj.get(field)
            .map(|x| {
                x.as_f64().ok_or_else(|| {
                    invalid(
                        origin,
                        format!("`motion_capture.{field}` must be a number; found {x}"),
                    )
                })
            })
            .transpose()
    };
    let recentre = match obj.get("recentre") {
        None => false,
        Some(x) => x.as_bool().ok_or_else(|| {
            invalid(
                origin,
                format!("`motion_capture.recentre` must be true or false; found {x}"),
            )
        })?,
    };
    let joints = match obj.get("joints") {
        None => Vec::new(),
        Some(Value::Object(map)) => map
            .iter()
            .map(|(node, names)| {
                let names = match names {
                    Value::String(s) => vec![s.clone()],
                    Value::Array(_) => string_list(
                        origin,
                        Some(names),
                        &format!("motion_capture.joints.{node}"),
                    )?,
                    _ => {
                        return Err(invalid(
                            origin,
                            format!(
                                "`motion_capture.joints.{node}` must be a joint name or a list of \
                                 them; found {names}"
                            ),
                        ));
                    }
                };
                Ok((node.clone(), names))
            })
            .collect::<Result<_>>()?,
        Some(x) => {
            return Err(invalid(
                origin,
                format!(
                    "`motion_capture.joints` must be an object of node to joint names; found {x}"
                ),
            ));
        }
    };
    Ok(MotionCapture {
        fps: number("fps")?,
        height: number("height")?,
        recentre,
        joints,
    })
}

fn motion_capture_json(mc: &MotionCapture) -> Value {
    let mut v = json!({ "recentre": mc.recentre });
    if let Some(fps) = mc.fps {
        v["fps"] = json!(fps);
    }
    if let Some(h) = mc.height {
        v["height"] = json!(h);
    }
    if !mc.joints.is_empty() {
        let joints: serde_json::Map<String, Value> = mc
            .joints
            .iter()
            .map(|(node, names)| (node.clone(), json!(names)))
            .collect();
        v["joints"] = Value::Object(joints);
    }
    v
}

fn string_list(origin: &str, v: Option<&Value>, field: &str) -> Result<Vec<String>> {
    let list = v
        .and_then(Value::as_array)
        .ok_or_else(|| invalid(origin, format!("no `{field}` array of names")))?;
    list.iter()
        .enumerate()
        .map(|(i, n)| {
            n.as_str().map(str::to_string).ok_or_else(|| {
                invalid(
                    origin,
                    format!("`{field}`[{i}] is {n}, not a name (a string)"),
                )
            })
        })
        .collect()
}

/// `inward`: [child, parent] pairs, each end a node index or a node name.
fn links(origin: &str, v: Option<&Value>, nodes: &[String]) -> Result<Vec<(usize, usize)>> {
    let Some(v) = v else {
        return Ok(Vec::new());
    };
    let list = v
        .as_array()
        .ok_or_else(|| invalid(origin, "`inward` must be an array of [child, parent] pairs"))?;
    let end = |i: usize, x: &Value| -> Result<usize> {
        match x {
            Value::Number(n) => n
                .as_u64()
                .map(|n| n as usize)
                .ok_or_else(|| invalid(origin, format!("`inward`[{i}]: {x} is not a node index"))),
            Value::String(s) => nodes.iter().position(|n| n == s).ok_or_else(|| {
                invalid(
                    origin,
                    format!("`inward`[{i}] names `{s}`, which is not in `nodes`"),
                )
            }),
            _ => Err(invalid(
                origin,
                format!("`inward`[{i}]: {x} is neither an index nor a name"),
            )),
        }
    };
    list.iter()
        .enumerate()
        .map(|(i, pair)| match pair.as_array().map(Vec::as_slice) {
            Some([a, b]) => Ok((end(i, a)?, end(i, b)?)),
            _ => Err(invalid(
                origin,
                format!("`inward`[{i}] is {pair}, not a [child, parent] pair"),
            )),
        })
        .collect()
}
