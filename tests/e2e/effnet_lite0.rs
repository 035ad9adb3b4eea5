//! The pretrained `effnet-lite0` encoder end to end: the export script writes the
//! ONNX model and its spec, `raidstore features --encoder effnet-lite0` finds them by
//! name (here through `RAIDSTORE_MODELS`), and the features of the real LIBERO
//! fixture's frames equal the PyTorch model's on the same frames, turned upright and
//! preprocessed by torchvision, to 1e-4. `effnet-lite0-384` is the same model times
//! the export's fixed projection, checked the same way.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The reference: EfficientNet-Lite0 in PyTorch (the export script's own loader) on
/// the HDF5 frames of every (demo_key, step) in the Parquet rows, upright and through
/// torchvision, times the fixed projection to `project` dims unless it is 0; prints
/// the largest difference to the rows' features, the one frames left bottom-up would
/// give (which must be large: the flip is tested), and how far the projection's
/// columns are from orthonormal once its norm-keeping scale is taken out.
const REFERENCE: &str = r#"
import json, sys
import h5py, numpy as np, pyarrow.parquet as pq, torch
from torchvision import transforms
from torchvision.transforms import InterpolationMode
export_dir, fixture, rows_path, project = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
sys.path.insert(0, export_dir)
from export_effnet_lite0 import DIM, ProjectedLite0, load_model, projection
rows = pq.read_table(rows_path).to_pylist()
with h5py.File(fixture, "r") as f:
    conv = f["data"].attrs["macros_image_convention"]
    conv = conv.decode() if isinstance(conv, bytes) else str(conv)
    stored = np.stack([f[f"data/{r['demo_key']}/obs/agentview_rgb"][r["step"]] for r in rows])
model = load_model()
orthonormality = 0.0
if project:
    p = projection(project)
    g = (p.T @ p).numpy() * project / DIM
    orthonormality = float(np.abs(g - np.eye(project)).max())
    model = ProjectedLite0(model, p).eval()
t = transforms.Compose([
    transforms.Resize(224, interpolation=InterpolationMode.BILINEAR, antialias=True),
    transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225]),
])
def features(frames):
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
    with torch.no_grad():
        return model(t(x)).numpy()
got = np.array([r["feat"] for r in rows], dtype=np.float32)
want = features(stored[:, ::-1] if conv == "opengl" else stored)
print(json.dumps({
    "n": len(rows), "dim": int(got.shape[1]), "convention": conv,
    "max_abs_diff": float(np.abs(got - want).max()),
    "unflipped_max_abs_diff": float(np.abs(got - features(stored)).max()),
    "max_abs_feature": float(np.abs(want).max()),
    "orthonormality": orthonormality,
}))
"#;

fn export_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("features/export")
}

/// Runs `raidstore` with `RAIDSTORE_MODELS=models`; returns stdout, asserting success.
fn ok_with_models(store: &str, models: &Path, args: &[&str]) -> String {
    let m = models.display().to_string();
    let out = run_env(store, args, &[("RAIDSTORE_MODELS", &m)]);
    assert!(
        out.status.success(),
        "raidstore {args:?}:\n{}",
        stderr(&out)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs the export script into `models/<name>` (with `--project DIM` when given) and
/// checks the ONNX Runtime vs PyTorch line it prints.
fn export(models: &Path, name: &str, project: Option<u32>) {
    let mut cmd = Command::new(python());
    cmd.arg(export_dir().join("export_effnet_lite0.py"))
        .arg("--out")
        .arg(models.join(name));
    if let Some(dim) = project {
        cmd.args(["--project", &dim.to_string()]);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let check: serde_json::Value = stdout
        .lines()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no check line in {stdout}"));
    assert!(check["max_abs_diff"].as_f64().unwrap() <= 1e-4, "{check}");
}

/// The features of a store whose one encoder is `encoder`, compared with the PyTorch
/// reference, projected to `project` dims when given; asserts the 1e-4 bar and the flip.
fn features_match_pytorch(dir: &Path, store: &str, encoder: &str, project: Option<u32>) {
    let rows = dir.join("rows.parquet").display().to_string();
    sql_to_parquet(
        store,
        "SELECT e.demo_key, f.step, f.feat FROM features f JOIN episodes e USING (episode_id) \
         ORDER BY e.demo_key, f.step",
        &rows,
    );
    let fixture = fixture().display().to_string();
    let export = export_dir().display().to_string();
    let project_arg = project.unwrap_or(0).to_string();
    let r: serde_json::Value =
        serde_json::from_str(py(REFERENCE, &[&export, &fixture, &rows, &project_arg]).trim())
            .unwrap();
    let dim = project.unwrap_or(1280);
    assert_eq!(
        (r["n"].as_i64(), r["dim"].as_i64(), r["convention"].as_str()),
        (Some(50), Some(i64::from(dim)), Some("opengl")),
        "{r}"
    );
    let diff = r["max_abs_diff"].as_f64().unwrap();
    assert!(diff <= 1e-4, "max |raidstore - pytorch| = {diff}: {r}");
    // Frames the model saw upside down would be far off: the test sees the flip.
    assert!(r["unflipped_max_abs_diff"].as_f64().unwrap() > 1e-2, "{r}");
    assert!(r["orthonormality"].as_f64().unwrap() <= 1e-5, "{r}");
    println!("{encoder} vs PyTorch on the fixture: {r}");
}

#[test]
fn effnet_lite0_by_name_equals_pytorch_on_upright_libero_frames() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    export(&models, "effnet-lite0", None);

    let store = store_with_fixture(dir.path());
    let args = ["features", "--encoder", "effnet-lite0", "--batch", "16"];
    let out = ok_with_models(&store, &models, &args);
    assert!(
        out.contains("encoder effnet-lite0")
            && out.contains("1280 dims")
            && out.contains("50 steps encoded"),
        "{out}"
    );
    // Registered on its first commit; the name finds it again and finds nothing to do.
    let again = ok_with_models(&store, &models, &args);
    assert!(again.contains("0 steps encoded"), "{again}");
    // `--device cuda` takes the path of every ONNX encoder: with the CPU-only wheel
    // it fails naming the provider; where CUDA runs, the frames are already encoded.
    let cuda = run_env(
        &store,
        &["features", "--encoder", "effnet-lite0", "--device", "cuda"],
        &[("RAIDSTORE_MODELS", &models.display().to_string())],
    );
    if cuda.status.success() {
        let text = String::from_utf8_lossy(&cuda.stdout);
        assert!(text.contains("0 steps encoded"), "{text}");
    } else {
        assert!(
            stderr(&cuda).contains("CUDA execution provider"),
            "{}",
            stderr(&cuda)
        );
    }
    // The name selects its features in SQL too: f_t of every transition (T - 1 a demo).
    let q = "SELECT count(feat_t) AS n, min(array_length(feat_t)) AS d FROM transitions";
    let sql = ok_with_models(
        &store,
        &models,
        &["sql", q, "--format", "json", "--encoder", "effnet-lite0"],
    );
    let v: serde_json::Value = serde_json::from_str(&sql).unwrap();
    assert_eq!(
        (v[0]["n"].as_i64(), v[0]["d"].as_i64()),
        (Some(48), Some(1280)),
        "{v}"
    );
    let listed = ok(&store, &["encoders"]);
    assert!(
        listed.contains("effnet-lite0") && listed.contains("1280"),
        "{listed}"
    );
    features_match_pytorch(dir.path(), &store, "effnet-lite0", None);
}

#[test]
fn effnet_lite0_384_by_name_is_the_fixed_projection_of_the_pytorch_features() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    export(&models, "effnet-lite0-384", Some(384));
    let store = store_with_fixture(dir.path());
    let out = ok_with_models(
        &store,
        &models,
        &["features", "--encoder", "effnet-lite0-384"],
    );
    assert!(
        out.contains("encoder effnet-lite0-384")
            && out.contains("384 dims")
            && out.contains("50 steps encoded"),
        "{out}"
    );
    features_match_pytorch(dir.path(), &store, "effnet-lite0-384", Some(384));
}

#[test]
fn effnet_lite0_before_setup_says_how_to_install_it_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("no-models");
    std::fs::create_dir_all(&empty).unwrap();
    let store = store_with_fixture(dir.path());
    let before = format!("{}{}", tables(&store), ok(&store, &["encoders"]));
    let m = empty.display().to_string();
    let out = run_env(
        &store,
        &["features", "--encoder", "effnet-lite0"],
        &[("RAIDSTORE_MODELS", &m)],
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("`effnet-lite0` is not installed")
            && err.contains(&format!("{m}/effnet-lite0/effnet_lite0.json"))
            && err.contains("make setup"),
        "{err}"
    );
    let after = format!("{}{}", tables(&store), ok(&store, &["encoders"]));
    assert_eq!(before, after, "store changed");
}
