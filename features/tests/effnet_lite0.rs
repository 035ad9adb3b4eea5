//! The preprocessing of the installed `effnet-lite0` spec against torchvision's, on
//! real LIBERO frames (the fixture's agentview camera, 128 px, stored bottom-up).
//!
//! torchvision is the reference a PyTorch user of the model would write: the frames
//! turned upright, `/255`, `transforms.Resize(224, BILINEAR, antialias=True)` and
//! `transforms.Normalize` with ImageNet's mean and std, NCHW. The spec's own values
//! are not what is checked against: the reference hard-codes them.

use raid_features::encoder::Preprocess;
use raid_features::frame::is_bottom_up;
use raid_features::models::pretrained;
use raid_features::preprocess::ImagePreprocess;
use raid_features::{EncoderSpec, Frame};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The reference: writes the stored frames (uint8, as in the file), torchvision's
/// tensor (f32, N x 3 x 224 x 224) and a JSON line with the count and convention.
const TORCHVISION: &str = r#"
import json, sys
import h5py, numpy as np, torch
from torchvision import transforms
from torchvision.transforms import InterpolationMode
path, out = sys.argv[1], sys.argv[2]
with h5py.File(path, "r") as f:
    conv = f["data"].attrs["macros_image_convention"]
    conv = conv.decode() if isinstance(conv, bytes) else str(conv)
    frames = []
    for demo in ("demo_0", "demo_1"):
        a = f[f"data/{demo}/obs/agentview_rgb"]
        frames.append(a[np.linspace(0, len(a) - 1, 5).astype(int)])
stored = np.ascontiguousarray(np.concatenate(frames))
upright = stored[:, ::-1] if conv == "opengl" else stored
x = torch.from_numpy(np.ascontiguousarray(upright)).permute(0, 3, 1, 2).float() / 255.0
t = transforms.Compose([
    transforms.Resize(224, interpolation=InterpolationMode.BILINEAR, antialias=True),
    transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225]),
])
y = t(x).contiguous().numpy().astype(np.float32)
open(out + "/frames.u8", "wb").write(stored.tobytes())
open(out + "/torchvision.f32", "wb").write(y.tobytes())
print(json.dumps({"n": len(stored), "h": stored.shape[1], "w": stored.shape[2], "convention": conv}))
"#;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    let p = repo().join(".venv/bin/python");
    assert!(p.exists(), "{} missing: run `make setup`", p.display());
    p
}

/// The spec `make setup` installed (the test fails, not skips, without it).
fn installed_spec() -> EncoderSpec {
    let p = pretrained("effnet-lite0").expect("effnet-lite0 is a pretrained encoder");
    let path = p
        .installed()
        .unwrap_or_else(|| panic!("effnet-lite0 is not installed: run `{}`", p.setup));
    EncoderSpec::load(&path).unwrap()
}

#[test]
fn effnet_lite0_preprocessing_equals_torchvision_on_libero_frames() {
    let spec = installed_spec();
    let dir = tempfile::tempdir().unwrap();
    let fixture = repo().join("tests/data/libero_spatial_task0_demo.hdf5");
    let out = Command::new(python())
        .arg("-c")
        .arg(TORCHVISION)
        .arg(&fixture)
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let n = meta["n"].as_u64().unwrap() as usize;
    let (h, w) = (
        meta["h"].as_u64().unwrap() as usize,
        meta["w"].as_u64().unwrap() as usize,
    );
    let convention = meta["convention"].as_str().unwrap();
    assert_eq!((n, h, w, convention), (10, 128, 128, "opengl"));

    let stored = std::fs::read(dir.path().join("frames.u8")).unwrap();
    let want: Vec<f32> = std::fs::read(dir.path().join("torchvision.f32"))
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let frames: Vec<Frame<'_>> = stored
        .chunks_exact(h * w * 3)
        .map(|pixels| Frame {
            pixels,
            height: h,
            width: w,
            bottom_up: is_bottom_up(convention),
        })
        .collect();
    let got = ImagePreprocess::new(&spec).prepare(&frames).unwrap();
    assert_eq!(got.shape, vec![n, 3, 224, 224]);
    assert_eq!(got.data.len(), want.len());
    let diff = got
        .data
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    // Normalised values span about [-2.1, 2.6]; f32 rounding differs by ~1e-6.
    assert!(diff <= 1e-5, "max |rust - torchvision| = {diff}");
    println!("effnet-lite0 preprocessing: max |rust - torchvision| = {diff:e} over {n} frames");
}
