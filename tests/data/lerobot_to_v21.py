"""Rewrites a LeRobot v3.0 dataset (as lerobot 0.4.4 writes it) in the v2.1
layout, for the tests of `ingest lerobot` (lerobot 0.4.4 writes only v3.0).

usage: lerobot_to_v21.py SRC DST

v2.1 keeps one parquet file and one MP4 per episode and per camera,
`data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet` and
`videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4`, and
its metadata as JSON lines: `meta/episodes.jsonl`, `meta/tasks.jsonl` and
`meta/episodes_stats.jsonl`. Each episode's video is cut from the v3.0 file by
frame number and encoded again (libsvtav1, as lerobot's writer does).
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq

DATA = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


def main():
    src, dst = Path(sys.argv[1]), Path(sys.argv[2])
    shutil.rmtree(dst, ignore_errors=True)
    (dst / "meta").mkdir(parents=True)
    info = json.loads((src / "meta/info.json").read_text())
    episodes = pq.read_table(sorted((src / "meta/episodes").glob("chunk-*/file-*.parquet"))[0]).to_pylist()
    tasks = pq.read_table(src / "meta/tasks.parquet").to_pandas()
    data = pq.read_table(sorted((src / "data").glob("chunk-*/file-*.parquet"))[0])
    videos = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    with open(dst / "meta/tasks.jsonl", "w") as f:
        for text, row in tasks.iterrows():
            f.write(json.dumps({"task_index": int(row["task_index"]), "task": text}) + "\n")
    with open(dst / "meta/episodes.jsonl", "w") as f:
        for e in episodes:
            f.write(json.dumps({"episode_index": e["episode_index"], "tasks": e["tasks"], "length": e["length"]}) + "\n")
    with open(dst / "meta/episodes_stats.jsonl", "w") as f:
        for e in episodes:
            stats = {k[len("stats/"):]: v for k, v in e.items() if k.startswith("stats/")}
            f.write(json.dumps({"episode_index": e["episode_index"], "stats": stats}) + "\n")
    for e in episodes:
        i = e["episode_index"]
        names = {"episode_chunk": 0, "episode_index": i}
        rows = data.filter(pc.equal(data["episode_index"], i))
        out = dst / DATA.format(**names)
        out.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(rows, out)
        for key in videos:
            cut(src / info["video_path"].format(video_key=key, chunk_index=e[f"videos/{key}/chunk_index"],
                                                file_index=e[f"videos/{key}/file_index"]),
                round(e[f"videos/{key}/from_timestamp"] * info["fps"]), e["length"], info["fps"],
                dst / VIDEO.format(video_key=key, **names))
    info.update(codebase_version="v2.1", data_path=DATA, video_path=VIDEO if videos else None,
                total_chunks=1, total_videos=len(videos) * len(episodes))
    for key in ("data_files_size_in_mb", "video_files_size_in_mb"):
        info.pop(key, None)
    (dst / "meta/info.json").write_text(json.dumps(info, indent=4))


def cut(video, first, length, fps, out):
    """Frames first .. first + length of `video`, encoded again as their own MP4."""
    out.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-i", str(video),
                    "-vf", f"select='between(n,{first},{first + length - 1})',setpts=N/({fps}*TB)",
                    "-r", str(fps), "-c:v", "libsvtav1", "-g", "2", "-crf", "30", "-pix_fmt", "yuv420p",
                    str(out)], check=True)


if __name__ == "__main__":
    main()
