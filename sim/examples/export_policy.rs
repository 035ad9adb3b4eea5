//! Exports everything a deployed policy computes with, for the Python peer of
//! `benches/eval_vs_python.sh`: the built-in encoder's projection (recovered by
//! encoding the identity), the bank's served keys and z-scored actions, the kNN
//! world model's unit f_t and f_next, and the checkpoint's tensors.
//! `cargo run --release -p raid-sim --example export_policy -- STORE RUN OUT.safetensors`

use raid_bank::retrieval::normalise;
use raid_features::registry::{registered, reload};
use raid_features::{Device, InputBatch};
use raid_sim::policy::PolicySource;
use raid_sim::world::WorldModel;
use raid_store::Store;
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;

#[tokio::main]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (store, run, out) = (&args[1], &args[2], &args[3]);
    let store = Store::open(store).unwrap();
    let source = PolicySource::load(&store, run, None, &WorldModel::Knn)
        .await
        .unwrap();
    let entry = registered(&store, &source.checkpoint.meta.encoder_id)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        entry.info.kind, "builtin",
        "the peer reimplements the built-in encoder only"
    );
    let (mut enc, _) = reload(&entry, Device::Cpu).unwrap();
    let n_in = 16 * 16 * 3;
    let mut eye = vec![0f32; n_in * n_in];
    for i in 0..n_in {
        eye[i * n_in + i] = 1.0;
    }
    let projection = enc
        .encode(&InputBatch {
            data: eye,
            shape: vec![n_in, n_in],
        })
        .unwrap();
    let p = &source.bank.payload;
    let d = p.feat_dim;
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> =
        vec![("enc.projection".into(), vec![n_in, d], projection)];
    let served: Vec<usize> = (0..p.len()).filter(|r| p.served[*r]).collect();
    let rows = |rs: &[usize], v: &[f32], w: usize| -> Vec<f32> {
        rs.iter()
            .flat_map(|r| v[r * w..(r + 1) * w].to_vec())
            .collect()
    };
    tensors.push((
        "bank.keys".into(),
        vec![served.len(), 2 * d],
        rows(&served, &p.key, 2 * d),
    ));
    tensors.push((
        "bank.actions".into(),
        vec![served.len(), 7],
        rows(&served, &p.action_norm, 7),
    ));
    let train: Vec<usize> = (0..p.len()).filter(|r| p.train[*r]).collect();
    let mut unit = rows(&train, &p.feat_t, d);
    for row in unit.chunks_mut(d) {
        normalise(row);
    }
    tensors.push(("world.keys".into(), vec![train.len(), d], unit));
    tensors.push((
        "world.next".into(),
        vec![train.len(), d],
        rows(&train, &p.feat_next, d),
    ));
    for (name, (shape, values)) in &source.checkpoint.tensors {
        tensors.push((format!("head.{name}"), shape.clone(), values.clone()));
    }
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(&str, TensorView)> = bytes
        .iter()
        .map(|(n, s, b)| {
            (
                n.as_str(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .collect();
    let c = &source.checkpoint.meta.config;
    let meta = HashMap::from([
        ("model".to_string(), c.model.to_string()),
        ("k".to_string(), c.k.to_string()),
        ("camera".to_string(), source.camera().to_string()),
    ]);
    std::fs::write(
        out,
        safetensors::tensor::serialize(views, &Some(meta)).unwrap(),
    )
    .unwrap();
    println!("wrote {out}");
}
