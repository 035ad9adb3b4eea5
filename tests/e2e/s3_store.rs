//! End-to-end: the same ingest + SQL against an S3-compatible server (moto_server,
//! started on 127.0.0.1 by this test) behaves as on a local folder.

use crate::common::*;
use std::path::Path;

#[test]
fn ingest_and_sql_work_the_same_on_s3() {
    let moto = Moto::start();
    moto.create_bucket("raidstore-test");
    let store = "s3://raidstore-test/stores/one";
    let fx = fixture().display().to_string();

    let out = moto.ok(store, &["ingest", "libero", &fx]);
    assert!(out.contains("2 episodes, 50 steps"), "{out}");
    let csv = moto.ok(
        store,
        &[
            "sql",
            "SELECT task_name, count(*) AS n FROM transitions GROUP BY 1",
            "--format",
            "csv",
        ],
    );
    assert!(
        csv.contains(
            "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate,48"
        ),
        "{csv}"
    );

    let before = moto.ok(store, &["tables"]);
    let again = moto.ok(store, &["ingest", "libero", &fx]);
    assert!(again.contains("already ingested"), "{again}");
    assert_eq!(moto.ok(store, &["tables"]), before);

    // A bad file on S3 leaves the S3 store unchanged too.
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("bad_demo.hdf5");
    std::fs::write(&bad, "nope").unwrap();
    let out = moto.run(store, &["ingest", "libero", &bad.display().to_string()]);
    assert!(!out.status.success());
    assert_eq!(moto.ok(store, &["tables"]), before);

    // Local and S3 stores give the same rows.
    let local = d.path().join("local").display().to_string();
    ok(&local, &["ingest", "libero", &fx]);
    let q = "SELECT episode_id, step, action FROM transitions ORDER BY episode_id, step";
    assert_eq!(
        moto.ok(store, &["sql", q, "--format", "csv"]),
        ok(&local, &["sql", q, "--format", "csv"])
    );
    assert!(Path::new(&local)
        .join("tables/steps/_delta_log")
        .read_dir()
        .unwrap()
        .next()
        .is_some());
}

#[test]
fn banks_publish_resolve_verify_and_refuse_tampering_on_s3() {
    let moto = Moto::start();
    moto.create_bucket("raidstore-banks");
    let store = "s3://raidstore-banks/store";
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("synth");
    small_synth(&data, 2, 3, 5);
    let data = data.display().to_string();
    let local = d.path().join("local").display().to_string();
    for s in [store, local.as_str()] {
        let run = |args: &[&str]| {
            if s == store {
                moto.ok(s, args)
            } else {
                ok(s, args)
            }
        };
        run(&["ingest", "libero", &data]);
        run(&["features"]);
        let out = run(&["bank", "build", "b", "--dataset", "synthetic_libero"]);
        assert!(out.contains("new snapshot"), "{out}");
    }
    let id = moto.ok(store, &["bank", "resolve", "b"]).trim().to_string();
    // Same inputs on S3 and on a local folder: the same bank.
    assert_eq!(id, ok(&local, &["bank", "resolve", "b"]).trim());
    let again = moto.ok(
        store,
        &["bank", "build", "b", "--dataset", "synthetic_libero"],
    );
    assert!(
        again.contains("already published, nothing written"),
        "{again}"
    );
    assert!(moto.ok(store, &["bank", "verify", "b"]).contains(": ok"));
    moto.ok(store, &["bank", "tag", "b", "stable"]);
    assert_eq!(moto.ok(store, &["bank", "resolve", "b@stable"]).trim(), id);
    let sql = moto.ok(
        store,
        &[
            "sql",
            "SELECT name, bank_id, tags FROM banks",
            "--format",
            "csv",
        ],
    );
    assert!(
        sql.contains(&id) && sql.contains("latest") && sql.contains("stable"),
        "{sql}"
    );

    // Flip one byte of the payload's segment in the bucket: loading refuses it.
    let script = "import sys, json, boto3\n\
        s3 = boto3.client('s3', endpoint_url=sys.argv[1], aws_access_key_id='testing', \
        aws_secret_access_key='testing', region_name='us-east-1')\n\
        m = s3.get_object(Bucket='raidstore-banks', Key='store/banks/b/' + sys.argv[2] + '/manifest.json')\n\
        sha = json.loads(m['Body'].read())['payload']['segments'][0]['sha256']\n\
        key = 'store/banks/b/segments/' + sha + '.arrow'\n\
        b = bytearray(s3.get_object(Bucket='raidstore-banks', Key=key)['Body'].read())\n\
        b[len(b) // 2] ^= 1\n\
        s3.put_object(Bucket='raidstore-banks', Key=key, Body=bytes(b))";
    py(script, &[&moto.endpoint, &id]);
    let out = moto.run(store, &["bank", "verify", "b"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("the payload was changed after publishing"),
        "{}",
        stderr(&out)
    );
}
