//! Which camera frames a window feeds MMGCN, and loading them from image files. The authors
//! sample their 30 fps videos at 1 fps, taking the frame in the middle of each second (15, 45,
//! 75, ... of the window); the model takes them as (N, 3, Ti, H, W), RGB in [0, 1].

use std::path::Path;

use mmgcn_reference::HostTensor;

use crate::error::{Error, Result};

/// Frames per second of the motion (and of the videos the frames come from).
pub const MOTION_FPS: usize = 30;

/// Indices (within a window of `t` motion frames) of the camera frames the model sees: the
/// middle frame of every second that has one, `15, 45, 75, ...` below `t`.
pub fn sampled_frames(t: usize) -> Vec<usize> {
    (MOTION_FPS / 2..t).step_by(MOTION_FPS).collect()
}

/// The files of the frames a window of `t` motion frames starting at `start` sees, from the
/// per-frame files of a whole recording (`all[i]` is frame i at 30 fps; None: no file for
/// that frame, an error only when the window samples it).
pub fn select_frames<P: AsRef<Path>>(all: &[Option<P>], start: usize, t: usize) -> Result<Vec<&P>> {
    let picks = sampled_frames(t);
    if picks.is_empty() {
        return Err(Error::Invalid {
            what: "frames".into(),
            message: format!(
                "a window of T = {t} frames has no camera frame (the first is frame {} of the \
                 window)",
                MOTION_FPS / 2
            ),
        });
    }
    picks
        .iter()
        .map(|&i| match all.get(start + i) {
            Some(Some(p)) => Ok(p),
            Some(None) => Err(Error::Invalid {
                what: "frames".into(),
                message: format!(
                    "the window at frame {start} with T = {t} needs frame {}, but the \
                     recording's entry for it is null (no image file)",
                    start + i
                ),
            }),
            None => Err(Error::Invalid {
                what: "frames".into(),
                message: format!(
                    "the window at frame {start} with T = {t} needs frame {}, but the recording \
                     has {} frame files",
                    start + i,
                    all.len()
                ),
            }),
        })
        .collect()
}

/// Checks that `ti` camera frames are what a window of `t` motion frames samples.
pub fn check_frame_count(ti: usize, t: usize) -> Result<()> {
    let want = sampled_frames(t).len();
    if ti != want {
        return Err(Error::Invalid {
            what: "frames".into(),
            message: format!(
                "{ti} camera frames for a window of T = {t}: 1 fps sampling gives {want} (frames \
                 {:?})",
                sampled_frames(t)
            ),
        });
    }
    Ok(())
}

/// Loads image files (PNG or JPEG) as one window of frames (1, 3, Ti, H, W), RGB in [0, 1].
/// Every file must have the same size unless `resize` = (H, W) is given, in which case each is
/// resized (bilinear) to it.
pub fn load_frames<P: AsRef<Path>>(
    paths: &[P],
    resize: Option<(usize, usize)>,
) -> Result<HostTensor> {
    if paths.is_empty() {
        return Err(Error::Invalid {
            what: "frames".into(),
            message: "no image files given".into(),
        });
    }
    let mut size: Option<(usize, usize, String)> = None;
    let mut pictures: Vec<Vec<u8>> = Vec::with_capacity(paths.len());
    for p in paths {
        let path = p.as_ref();
        let img = image::open(path).map_err(|e| match e {
            image::ImageError::IoError(source) => Error::Io {
                path: path.to_path_buf(),
                source,
            },
            other => Error::Invalid {
                what: path.display().to_string(),
                message: format!("not a readable PNG or JPEG image: {other}"),
            },
        })?;
        let img = match resize {
            Some((h, w)) if (img.height() as usize, img.width() as usize) != (h, w) => {
                img.resize_exact(w as u32, h as u32, image::imageops::FilterType::Triangle)
            }
            _ => img,
        };
        let rgb = img.to_rgb8();
        let (h, w) = (rgb.height() as usize, rgb.width() as usize);
        match &size {
            None => size = Some((h, w, path.display().to_string())),
            Some((h0, w0, first)) if (*h0, *w0) != (h, w) => {
                return Err(Error::Invalid {
                    what: path.display().to_string(),
                    message: format!(
                        "is {w}x{h}, but {first} is {w0}x{h0}: frames of one window must share \
                         a size (or ask for a resize)"
                    ),
                });
            }
            _ => {}
        }
        pictures.push(rgb.into_raw());
    }
    let (h, w, _) = size.expect("at least one frame");
    Ok(rgb_frames(&pictures, h, w))
}

/// Pictures as RGB bytes in row order, (H, W, 3) each, -> one window of frames
/// (1, 3, Ti, H, W) in [0, 1].
pub(crate) fn rgb_frames(pictures: &[Vec<u8>], h: usize, w: usize) -> HostTensor {
    let (ti, plane) = (pictures.len(), h * w);
    let mut data = vec![0f32; 3 * ti * plane];
    for (k, bytes) in pictures.iter().enumerate() {
        assert_eq!(
            bytes.len(),
            3 * plane,
            "picture {k} is not {h} x {w} x 3 bytes"
        );
        for (i, px) in bytes.chunks_exact(3).enumerate() {
            for c in 0..3 {
                data[(c * ti + k) * plane + i] = px[c] as f32 / 255.0;
            }
        }
    }
    HostTensor::new([1, 3, ti, h, w], data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_frame_per_second_from_the_middle() {
        assert_eq!(sampled_frames(120), vec![15, 45, 75, 105]);
        assert_eq!(sampled_frames(90), vec![15, 45, 75]);
        assert_eq!(sampled_frames(16), vec![15]);
        assert!(sampled_frames(15).is_empty());
        assert_eq!(sampled_frames(360).len(), 12);
    }

    #[test]
    fn frames_are_selected_from_a_recording() {
        let mut all: Vec<Option<String>> =
            (0..200).map(|i| Some(format!("frame{i:04}.png"))).collect();
        let picked = select_frames(&all, 30, 120).unwrap();
        let name = |i: usize| all[i].as_ref().unwrap();
        assert_eq!(picked, vec![name(45), name(75), name(105), name(135)]);
        all[46] = None;
        assert!(select_frames(&all, 30, 120).is_ok());
        all[45] = None;
        let e = select_frames(&all, 30, 120).unwrap_err().to_string();
        assert!(e.contains("needs frame 45") && e.contains("null"), "{e}");
        let e = select_frames(&all, 100, 120).unwrap_err().to_string();
        assert!(
            e.contains("needs frame 205") && e.contains("200 frame files"),
            "{e}"
        );
        assert!(check_frame_count(4, 120).is_ok());
        let e = check_frame_count(2, 120).unwrap_err().to_string();
        assert!(e.contains("gives 4"), "{e}");
    }
}
