//! The Kubernetes manifests in `deploy/` hold what each role needs: every container
//! runs a command this binary accepts, reads the store from the Secret, and uses
//! the one image; the features Jobs are Indexed Jobs with one shard per completion;
//! the rebuild CronJob runs a valid pipeline file nightly, one at a time; every
//! Service reaches a named port of exactly one Deployment's pods.

use serde_yaml_ng::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Secret every pod takes its store and credentials from.
const SECRET: &str = "raidstore-store";
/// The image every role runs (any tag).
const IMAGE: &str = "ghcr.io/raidstore/raidstore";

fn deploy_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy")
}

/// Every document of every manifest, with its file's name.
fn documents() -> Vec<(String, Value)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(deploy_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    assert!(files.len() >= 5, "{files:?}");
    let mut docs = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let name = f.file_name().unwrap().to_string_lossy().to_string();
        for doc in serde_yaml_ng::Deserializer::from_str(&text) {
            let v: Value = serde::Deserialize::deserialize(doc)
                .unwrap_or_else(|e| panic!("{name}: not YAML: {e}"));
            for key in ["apiVersion", "kind", "metadata"] {
                assert!(!v[key].is_null(), "{name}: a document without `{key}`");
            }
            docs.push((name.clone(), v));
        }
    }
    docs
}

fn kind(v: &Value) -> &str {
    v["kind"].as_str().unwrap()
}

fn name(v: &Value) -> &str {
    v["metadata"]["name"].as_str().unwrap()
}

/// The pod template's spec of a workload (None: not a workload).
fn pod_spec(v: &Value) -> Option<&Value> {
    match kind(v) {
        "Job" | "Deployment" => Some(&v["spec"]["template"]["spec"]),
        "CronJob" => Some(&v["spec"]["jobTemplate"]["spec"]["template"]["spec"]),
        _ => None,
    }
}

fn strings(v: &Value) -> Vec<String> {
    v.as_sequence()
        .map(|s| s.iter().map(|x| x.as_str().unwrap().to_string()).collect())
        .unwrap_or_default()
}

/// The value after `flag` in `args`.
fn flag<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    let at = args.iter().position(|a| a == flag)?;
    args.get(at + 1).map(String::as_str)
}

fn containers(pod: &Value) -> &Vec<Value> {
    pod["containers"].as_sequence().expect("containers")
}

#[test]
fn every_container_runs_a_command_the_binary_accepts_with_the_store_from_the_secret() {
    let docs = documents();
    let secret = docs
        .iter()
        .find(|(_, d)| kind(d) == "Secret" && name(d) == SECRET)
        .map(|(_, d)| d)
        .expect("secret.example.yaml defines the store Secret");
    for key in [
        "RAIDSTORE_STORE",
        "AWS_ACCESS_KEY_ID",
        "AWS_SECRET_ACCESS_KEY",
    ] {
        assert!(
            !secret["stringData"][key].is_null(),
            "the Secret lacks {key}"
        );
    }
    let mut seen = 0;
    for (file, doc) in &docs {
        let Some(pod) = pod_spec(doc) else { continue };
        for c in containers(pod) {
            seen += 1;
            let image = c["image"].as_str().unwrap();
            assert!(
                image.starts_with(&format!("{IMAGE}:")),
                "{file}: image {image}"
            );
            assert_eq!(strings(&c["command"]), ["raidstore"], "{file}");
            let from_secret = c["envFrom"]
                .as_sequence()
                .into_iter()
                .flatten()
                .any(|e| e["secretRef"]["name"].as_str() == Some(SECRET));
            assert!(from_secret, "{file}: container does not read the Secret");
            // Kubernetes expands $(VAR) from the container's env: stand in a value.
            let args: Vec<String> = strings(&c["args"])
                .into_iter()
                .map(|a| {
                    if a.starts_with("$(") {
                        "10.0.0.7".into()
                    } else {
                        a
                    }
                })
                .collect();
            let out = Command::new(env!("CARGO_BIN_EXE_raidstore"))
                .args(&args)
                .arg("--help")
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{file}: `raidstore {}` is refused:\n{}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    assert!(seen >= 6, "{seen} containers");
}

#[test]
fn the_features_jobs_are_indexed_with_one_shard_per_completion_and_the_gpu_one_asks_for_gpus() {
    let docs = documents();
    let jobs: Vec<&Value> = docs
        .iter()
        .filter(|(_, d)| kind(d) == "Job")
        .map(|(_, d)| d)
        .collect();
    assert!(jobs.len() >= 2, "a CPU and a GPU features Job");
    let mut gpu = 0;
    for job in jobs {
        let spec = &job["spec"];
        assert_eq!(
            spec["completionMode"].as_str(),
            Some("Indexed"),
            "{}",
            name(job)
        );
        let completions = spec["completions"].as_u64().unwrap();
        assert_eq!(spec["parallelism"].as_u64(), Some(completions));
        assert!(
            spec["backoffLimitPerIndex"].as_u64().is_some(),
            "a failed shard is retried alone"
        );
        let pod = pod_spec(job).unwrap();
        assert_eq!(pod["restartPolicy"].as_str(), Some("Never"));
        let c = &containers(pod)[0];
        let args = strings(&c["args"]);
        assert_eq!(args[0], "features");
        assert_eq!(
            flag(&args, "--shards"),
            Some(completions.to_string().as_str())
        );
        assert!(
            flag(&args, "--shard").is_none(),
            "the index comes from the Job"
        );
        if flag(&args, "--device") == Some("cuda") {
            gpu += 1;
            assert!(c["resources"]["limits"]["nvidia.com/gpu"].as_u64().unwrap() >= 1);
        }
    }
    assert_eq!(gpu, 1, "one GPU variant");
}

#[test]
fn the_rebuild_cronjob_runs_a_valid_pipeline_file_nightly_one_at_a_time() {
    let docs = documents();
    let cron = docs
        .iter()
        .map(|(_, d)| d)
        .find(|d| kind(d) == "CronJob")
        .expect("a CronJob");
    let spec = &cron["spec"];
    assert_eq!(spec["concurrencyPolicy"].as_str(), Some("Forbid"));
    let zone = spec["timeZone"].as_str().unwrap_or("UTC");
    raid_service::Schedule::parse(spec["schedule"].as_str().unwrap(), zone)
        .expect("the schedule is a cron expression raidstore reads");
    let pod = pod_spec(cron).unwrap();
    let c = &containers(pod)[0];
    let args = strings(&c["args"]);
    assert_eq!(args[0], "rebuild");
    let config = Path::new(flag(&args, "--config").unwrap());
    // The pipeline file is a key of a ConfigMap mounted at the file's folder.
    let mount = c["volumeMounts"]
        .as_sequence()
        .unwrap()
        .iter()
        .find(|m| Path::new(m["mountPath"].as_str().unwrap()) == config.parent().unwrap())
        .expect("the config's folder is mounted");
    let volume = pod["volumes"]
        .as_sequence()
        .unwrap()
        .iter()
        .find(|v| v["name"] == mount["name"])
        .unwrap();
    let map_name = volume["configMap"]["name"].as_str().unwrap();
    let map = docs
        .iter()
        .map(|(_, d)| d)
        .find(|d| kind(d) == "ConfigMap" && name(d) == map_name)
        .expect("the ConfigMap is defined");
    let key = config.file_name().unwrap().to_str().unwrap();
    let text = map["data"][key]
        .as_str()
        .expect("the ConfigMap holds the file");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(key);
    std::fs::write(&path, text).unwrap();
    let loaded = raid_service::PipelineConfig::load(&path).expect("a valid pipeline file");
    assert!(!loaded.config.sources.is_empty() && !loaded.config.banks.is_empty());
}

#[test]
fn every_service_reaches_a_named_port_of_exactly_one_deployment() {
    let docs = documents();
    let deployments: Vec<&Value> = docs
        .iter()
        .map(|(_, d)| d)
        .filter(|d| kind(d) == "Deployment")
        .collect();
    let services: Vec<&Value> = docs
        .iter()
        .map(|(_, d)| d)
        .filter(|d| kind(d) == "Service")
        .collect();
    assert!(services.len() >= 2, "serve and the Ballista scheduler");
    for d in &deployments {
        let selector = &d["spec"]["selector"]["matchLabels"];
        let labels = &d["spec"]["template"]["metadata"]["labels"];
        for (k, v) in selector.as_mapping().unwrap() {
            assert_eq!(
                &labels[k],
                v,
                "{}: the selector must match its pods",
                name(d)
            );
        }
    }
    for s in services {
        let selector = s["spec"]["selector"].as_mapping().unwrap();
        let matched: Vec<&&Value> = deployments
            .iter()
            .filter(|d| {
                let labels = &d["spec"]["template"]["metadata"]["labels"];
                selector.iter().all(|(k, v)| &labels[k] == v)
            })
            .collect();
        assert_eq!(matched.len(), 1, "service {}", name(s));
        let c = &containers(pod_spec(matched[0]).unwrap())[0];
        let args = strings(&c["args"]);
        let listen = flag(&args, "--addr").or(flag(&args, "--bind")).unwrap();
        let listen_port: u64 = listen.rsplit(':').next().unwrap().parse().unwrap();
        for p in s["spec"]["ports"].as_sequence().unwrap() {
            let target = p["targetPort"].as_str().unwrap();
            let port = c["ports"]
                .as_sequence()
                .unwrap()
                .iter()
                .find(|cp| cp["name"].as_str() == Some(target))
                .unwrap_or_else(|| panic!("service {}: no container port {target}", name(s)));
            assert_eq!(
                port["containerPort"].as_u64(),
                Some(listen_port),
                "{}",
                name(s)
            );
        }
    }
}
