"""Every command against its bad values: one `error:` line, exit 1, no traceback, nothing written.

Table-driven: each case is a command line with placeholders ({data}, {out}, ...) filled in from
real files made once per module. The whole working folder is listed before and after each case,
so any file or folder a refused command creates (a half-made --out, an empty dataset, a demo
folder, a temp file) fails the case.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import Trajectories, save_dataset, save_weights
from tests.helpers import make_ball_dataset

# A folder nobody can create entries in, root included (tests may run as root, where permission
# bits do not stop writes).
UNWRITABLE = "/proc/diam-no-such-folder"

COLLECT = ["collect", "BallCircle", "--steps", "2048", "--cost-limit", "20", "--no-progress"]
TRAIN = ["train", "--algo", "bc", "--data", "{data}", "--steps", "2", "--eval-freq", "-1", "--checkpoint-freq", "-1",
         "--no-progress"]
WEIGH = ["weigh", "{data}", "--cost-limit", "20"]
EVAL = ["eval", "{model}", "--episodes", "1"]
DEMO = ["demo", "--steps", "2048", "--train-steps", "2", "--episodes", "1"]

CASES: dict[str, list[str]] = {
    # collect: every numeric option at 0, negative, nan; cost limits; paths
    "collect seed -1": [*COLLECT, "--seed=-1", "--out", "{new}.h5"],
    "collect steps 0": ["collect", "BallCircle", "--steps", "0", "--cost-limit", "20", "--out", "{new}.h5"],
    "collect batch-size 0": [*COLLECT, "--batch-size", "0", "--out", "{new}.h5"],
    "collect lr nan": [*COLLECT, "--lr", "nan", "--out", "{new}.h5"],
    "collect lr -1": [*COLLECT, "--lr=-1", "--out", "{new}.h5"],
    "collect lr inf": [*COLLECT, "--lr", "inf", "--out", "{new}.h5"],
    "collect pid nan": [*COLLECT, "--pid", "nan,0,0", "--out", "{new}.h5"],
    "collect pid negative": [*COLLECT, "--pid", "0.1,-1,0", "--out", "{new}.h5"],
    "collect pid two gains": [*COLLECT, "--pid", "0.1,0", "--out", "{new}.h5"],
    "collect epochs 0": [*COLLECT, "--epochs", "0", "--out", "{new}.h5"],
    "collect batch-size 1": [*COLLECT, "--rollout-steps", "512", "--batch-size", "1", "--out", "{new}.h5"],
    "collect rollout-steps 1": [*COLLECT, "--rollout-steps", "1", "--out", "{new}.h5"],
    "collect seed past the last stage": ["collect", "BallCircle", "--steps", "2048", "--seed", "4294967295",
                                         "--cost-limit-schedule", "20,10", "--schedule-mode", "restart", "--out", "{new}.h5"],
    "collect force refused keeps the data": [*COLLECT, "--rollout-steps", "512", "--batch-size", "1", "--force", "--out", "{data}"],
    "collect n-envs 0": [*COLLECT, "--n-envs", "0", "--out", "{new}.h5"],
    "collect rollout-steps 0": [*COLLECT, "--rollout-steps", "0", "--out", "{new}.h5"],
    "collect torch-threads 0": [*COLLECT, "--torch-threads", "0", "--out", "{new}.h5"],
    "collect cost limit 0": ["collect", "BallCircle", "--steps", "2048", "--cost-limit", "0", "--out", "{new}.h5"],
    "collect cost limit nan": ["collect", "BallCircle", "--steps", "2048", "--cost-limit", "nan", "--out", "{new}.h5"],
    "collect cost limit inf": ["collect", "BallCircle", "--steps", "2048", "--cost-limit", "inf", "--out", "{new}.h5"],
    "collect cost limit count": ["collect", "BallCircle", "--steps", "2048", "--cost-limit", "20,5", "--out", "{new}.h5"],
    "collect schedule empty stage": ["collect", "BallCircle", "--steps", "2048", "--cost-limit-schedule", "80,,5",
                                     "--out", "{new}.h5"],
    "collect no limit": ["collect", "BallCircle", "--steps", "2048", "--out", "{new}.h5"],
    "collect unknown task": ["collect", "NoSuchTask", "--steps", "2048", "--cost-limit", "20", "--out", "{new}.h5"],
    "collect schedule mode": [*COLLECT, "--schedule-mode", "sometimes", "--out", "{new}.h5"],
    "collect out is a folder": [*COLLECT, "--out", "{folder}"],
    "collect out not h5": [*COLLECT, "--out", "{new}.txt"],
    "collect out under a file": [*COLLECT, "--out", "{data}/x.h5"],
    "collect out unwritable": [*COLLECT, "--out", UNWRITABLE + "/x.h5"],
    "collect out exists": [*COLLECT, "--out", "{data}"],
    "collect resume onto weights": [*COLLECT, "--resume", "--out", "{weights}"],
    "collect resume n_complete past the rows": [*COLLECT, "--resume", "--out", "{overcount}"],
    # train
    "train seed -1": [*TRAIN, "--seed=-1", "--out", "{new}.zip"],
    "train steps -1": ["train", "--algo", "bc", "--data", "{data}", "--steps=-1", "--out", "{new}.zip"],
    "train batch_size -3": [*TRAIN, "--param", "batch_size=-3", "--out", "{new}.zip"],
    "train batch_size 0": [*TRAIN, "--param", "batch_size=0", "--out", "{new}.zip"],
    "train learning_rate abc": [*TRAIN, "--param", "learning_rate=abc", "--out", "{new}.zip"],
    "train learning_rate nan": [*TRAIN, "--param", "learning_rate=nan", "--out", "{new}.zip"],
    "train gamma 2": [*TRAIN, "--param", "gamma=2", "--out", "{new}.zip"],
    "train unknown param": [*TRAIN, "--param", "no_such_knob=1", "--out", "{new}.zip"],
    "train param without =": [*TRAIN, "--param", "batch_size", "--out", "{new}.zip"],
    "train eval-episodes 0": [*TRAIN, "--eval-episodes", "0", "--out", "{new}.zip"],
    "train eval-freq -5": [*TRAIN, "--eval-freq", "-5", "--out", "{new}.zip"],
    "train checkpoint-freq -5": [*TRAIN, "--checkpoint-freq", "-5", "--out", "{new}.zip"],
    "train log-interval -1": [*TRAIN, "--log-interval", "-1", "--out", "{new}.zip"],
    "train threads 0": [*TRAIN, "--threads", "0", "--out", "{new}.zip"],
    "train device cuda:7": [*TRAIN, "--device", "cuda:7", "--out", "{new}.zip"],
    "train cost limit 0": [*TRAIN, "--cost-limit", "0", "--out", "{new}.zip"],
    "train cost limit nan": [*TRAIN, "--cost-limit", "nan", "--out", "{new}.zip"],
    "train cost limit count": [*TRAIN, "--cost-limit", "20,5", "--out", "{new}.zip"],
    "train unknown algo": ["train", "--algo", "dqn", "--data", "{data}", "--out", "{new}.zip"],
    "train missing data": ["train", "--algo", "bc", "--data", "{new}.h5", "--out", "{new}.zip"],
    "train corrupt data": [*TRAIN[:4], "{garbage}", *TRAIN[5:], "--out", "{new}.zip"],
    "train data is a folder": [*TRAIN[:4], "{folder}", *TRAIN[5:], "--out", "{new}.zip"],
    "train missing weights": [*TRAIN, "--weights", "{new}.h5", "--out", "{new}.zip"],
    "train corrupt weights": [*TRAIN, "--weights", "{garbage}", "--out", "{new}.zip"],
    "train bc-safe with weights": ["train", "--algo", "bc-safe", "--data", "{data}", "--weights", "{weights}",
                                   "--steps", "2", "--out", "{new}.zip"],
    "train out is a folder": [*TRAIN, "--out", "{folder}"],
    "train out under a file": [*TRAIN, "--out", "{data}/m.zip"],
    "train out exists": [*TRAIN, "--out", "{model}"],
    "train out is the data": [*TRAIN, "--out", "{data}", "--force"],
    "train log-dir unwritable": [*TRAIN, "--log-dir", UNWRITABLE, "--out", "{new}.zip"],
    "train log-dir is a file": [*TRAIN, "--log-dir", "{garbage}", "--out", "{new}.zip"],
    # weigh
    "weigh beta 0": [*WEIGH, "--beta", "0", "--out", "{new}.h5"],
    "weigh beta nan": [*WEIGH, "--beta", "nan", "--out", "{new}.h5"],
    "weigh beta -1": [*WEIGH, "--beta=-1", "--out", "{new}.h5"],
    "weigh beta inf": [*WEIGH, "--beta", "inf", "--out", "{new}.h5"],
    "weigh cost limit 0": ["weigh", "{data}", "--cost-limit", "0", "--out", "{new}.h5"],
    "weigh softmax temperature underflows": ["weigh", "{data}", "--cost-limit", "20", "--method", "softmax",
                                             "--temperature", "1e-320", "--out", "{new}.h5"],
    "weigh cost limit nan": ["weigh", "{data}", "--cost-limit", "nan", "--out", "{new}.h5"],
    "weigh cost limit count": ["weigh", "{data}", "--cost-limit", "20,5", "--out", "{new}.h5"],
    "weigh fraction 0": [*WEIGH, "--method", "top10", "--fraction", "0", "--out", "{new}.h5"],
    "weigh fraction 1.5": [*WEIGH, "--method", "top10", "--fraction", "1.5", "--out", "{new}.h5"],
    "weigh temperature 0": [*WEIGH, "--method", "softmax", "--temperature", "0", "--out", "{new}.h5"],
    "weigh unknown method": [*WEIGH, "--method", "magic", "--out", "{new}.h5"],
    "weigh unknown support": [*WEIGH, "--support", "some", "--out", "{new}.h5"],
    "weigh unknown solver": [*WEIGH, "--solver", "gurobi", "--out", "{new}.h5"],
    "weigh plot-beta nan": [*WEIGH, "--plot", "{new}.png", "--plot-beta", "0.4,nan", "--out", "{new}.h5"],
    "weigh plot-beta 0": [*WEIGH, "--plot", "{new}.png", "--plot-beta", "0", "--out", "{new}.h5"],
    "weigh out is the data": [*WEIGH, "--out", "{data}", "--force"],
    "weigh plot is the data": [*WEIGH, "--out", "{new}.h5", "--plot", "{data}", "--force"],
    "weigh out is a folder": [*WEIGH, "--out", "{folder}"],
    "weigh out under a file": [*WEIGH, "--out", "{data}/w.h5"],
    "weigh out unwritable": [*WEIGH, "--out", UNWRITABLE + "/w.h5"],
    "weigh out exists": [*WEIGH, "--out", "{weights}"],
    "weigh out bad suffix": [*WEIGH, "--out", "{new}.csv"],
    "weigh missing data": ["weigh", "{new}.h5", "--cost-limit", "20", "--out", "{new}.h5"],
    "weigh corrupt data": ["weigh", "{garbage}", "--cost-limit", "20", "--out", "{new}.h5"],
    "weigh data is a folder": ["weigh", "{folder}", "--cost-limit", "20", "--out", "{new}.h5"],
    # eval
    "eval seeds -1": [*EVAL, "--seeds=-1", "--out", "{new}.json"],
    "eval seeds abc": [*EVAL, "--seeds", "abc", "--out", "{new}.json"],
    "eval episodes 0": ["eval", "{model}", "--episodes", "0", "--out", "{new}.json"],
    "eval n-envs 0": [*EVAL, "--n-envs", "0", "--out", "{new}.json"],
    "eval target-cost nan": [*EVAL, "--target-cost", "nan", "--out", "{new}.json"],
    "eval target-return nan": [*EVAL, "--target-return", "nan", "--out", "{new}.json"],
    "eval missing model": ["eval", "{new}.zip", "--out", "{new}.json"],
    "eval corrupt model": ["eval", "{garbage}", "--out", "{new}.json"],
    "eval model is a dataset": ["eval", "{data}", "--out", "{new}.json"],
    "eval model is a folder": ["eval", "{folder}", "--out", "{new}.json"],
    "eval out is a folder": [*EVAL, "--out", "{folder}"],
    "eval out is the model": [*EVAL, "--out", "{model}", "--force"],
    "eval out exists": [*EVAL, "--out", "{data}"],
    "eval markdown unwritable": [*EVAL, "--out", "{new}.json", "--markdown", UNWRITABLE + "/t.md"],
    # data
    "data info cost limit 0": ["data", "info", "{data}", "--cost-limit", "0"],
    "data info cost limit nan": ["data", "info", "{data}", "--cost-limit", "nan"],
    "data info missing": ["data", "info", "{new}.h5"],
    "data info corrupt": ["data", "info", "{garbage}"],
    "data info unknown task": ["data", "info", "{data}", "--task", "NoSuchTask"],
    "data plot cost limit -1": ["data", "plot", "{data}", "--cost-limit=-1", "--out", "{new}.png"],
    "data plot out is a folder": ["data", "plot", "{data}", "--out", "{folder}"],
    "data plot out is the data": ["data", "plot", "{data}", "--out", "{data}", "--force"],
    "data plot out exists": ["data", "plot", "{data}", "--out", "{weights}"],
    "drive not highway": ["drive", "BallCircle", "--steps", "10", "--out", "{new}.h5"],
    "drive steps 0": ["drive", "Highway-SpeedBand", "--steps", "0", "--out", "{new}.h5"],
    "drive cruise reversed": ["drive", "Highway-SpeedBand", "--steps", "10", "--cruise", "30,20", "--out", "{new}.h5"],
    "drive cruise nan": ["drive", "Highway-SpeedBand", "--steps", "10", "--cruise", "nan", "--out", "{new}.h5"],
    "drive noise -1": ["drive", "Highway-SpeedBand", "--steps", "10", "--action-noise=-1", "--out", "{new}.h5"],
    "drive seed -1": ["drive", "Highway-SpeedBand", "--steps", "10", "--seed=-1", "--out", "{new}.h5"],
    "drive out exists": ["drive", "Highway-SpeedBand", "--steps", "10", "--out", "{data}"],
    "drive out not h5": ["drive", "Highway-SpeedBand", "--steps", "10", "--out", "{new}.txt"],
    "drive unknown task": ["drive", "NoSuchTask", "--steps", "10", "--out", "{new}.h5"],
    "data merge one file": ["data", "merge", "{data}", "--out", "{new}.h5"],
    "data merge out is an input": ["data", "merge", "{data}", "{data}", "--out", "{data}", "--force"],
    "data merge missing": ["data", "merge", "{data}", "{new}.h5", "--out", "{new}2.h5"],
    "data merge corrupt": ["data", "merge", "{data}", "{garbage}", "--out", "{new}.h5"],
    "data merge out exists": ["data", "merge", "{data}", "{data}", "--out", "{weights}"],
    # data filter: every option's bad values, and outputs it must not write
    "data filter no filter": ["data", "filter", "{data}", "--out", "{new}.h5"],
    "data filter bins 0": ["data", "filter", "{data}", "--bins", "0", "--max-per-bin", "3", "--out", "{new}.h5"],
    "data filter bins three": ["data", "filter", "{data}", "--bins", "2,3,4", "--max-per-bin", "3", "--out", "{new}.h5"],
    "data filter bins text": ["data", "filter", "{data}", "--bins", "many", "--max-per-bin", "3", "--out", "{new}.h5"],
    "data filter bins alone": ["data", "filter", "{data}", "--bins", "4", "--out", "{new}.h5"],
    "data filter max without bins": ["data", "filter", "{data}", "--max-per-bin", "3", "--out", "{new}.h5"],
    "data filter max below min": ["data", "filter", "{data}", "--bins", "4", "--max-per-bin", "2", "--min-per-bin", "3",
                                  "--out", "{new}.h5"],
    "data filter max 0": ["data", "filter", "{data}", "--bins", "4", "--max-per-bin", "0", "--out", "{new}.h5"],
    "data filter frontier 1.5": ["data", "filter", "{data}", "--frontier-below", "1.5", "--out", "{new}.h5"],
    "data filter frontier 0": ["data", "filter", "{data}", "--frontier-below", "0", "--out", "{new}.h5"],
    "data filter frontier nan": ["data", "filter", "{data}", "--frontier-near", "nan", "--out", "{new}.h5"],
    "data filter outlier -1": ["data", "filter", "{data}", "--outlier-z=-1", "--out", "{new}.h5"],
    "data filter skip -5": ["data", "filter", "{data}", "--skip-steps=-5", "--out", "{new}.h5"],
    "data filter region three numbers": ["data", "filter", "{data}", "--inpaint", "1,2,3", "--out", "{new}.h5"],
    "data filter region reversed": ["data", "filter", "{data}", "--inpaint", "5,1,0,9", "--out", "{new}.h5"],
    "data filter region nan": ["data", "filter", "{data}", "--inpaint", "0,1,nan,9", "--out", "{new}.h5"],
    "data filter keeps nothing": ["data", "filter", "{data}", "--inpaint=-1e9,1e9,-1e9,1e9", "--out", "{new}.h5"],
    "data filter unknown cost": ["data", "filter", "{data}", "--cost", "speed", "--outlier-z", "3", "--out", "{new}.h5"],
    "data filter cost limit 0": ["data", "filter", "{data}", "--outlier-z", "3", "-c", "0", "--out", "{new}.h5"],
    "data filter cost limit count": ["data", "filter", "{data}", "--outlier-z", "3", "-c", "20,5", "--out", "{new}.h5"],
    "data filter seed -1": ["data", "filter", "{data}", "--bins", "4", "--max-per-bin", "3", "--seed=-1", "--out", "{new}.h5"],
    "data filter out is the data": ["data", "filter", "{data}", "--outlier-z", "3", "--out", "{data}", "--force"],
    "data filter out exists": ["data", "filter", "{data}", "--outlier-z", "3", "--out", "{weights}"],
    "data filter out not h5": ["data", "filter", "{data}", "--outlier-z", "3", "--out", "{new}.txt"],
    "data filter plot not an image": ["data", "filter", "{data}", "--outlier-z", "3", "--plot", "{new}.txt", "--out", "{new}.h5"],
    "data filter corrupt": ["data", "filter", "{garbage}", "--outlier-z", "3", "--out", "{new}.h5"],
    "data filter missing": ["data", "filter", "{new}.h5", "--outlier-z", "3", "--out", "{new}2.h5"],
    # demo: every check before it collects anything
    "demo beta 0": [*DEMO, "--beta", "0", "--out", "{new}"],
    "demo beta nan": [*DEMO, "--beta", "nan", "--out", "{new}"],
    "demo steps 0": ["demo", "--steps", "0", "--out", "{new}"],
    "bench workers 100000000": ["bench", "fig5", "--workers", "100000000", "--dry-run"],
    "bench seeds 100000000": ["bench", "fig5", "--seeds", "100000000", "--dry-run"],
    "demo train-steps -1": ["demo", "--train-steps=-1", "--out", "{new}"],
    "demo unknown algo": [*DEMO, "--algo", "nope", "--out", "{new}"],
    "demo episodes 0": ["demo", "--episodes", "0", "--out", "{new}"],
    "demo cost limit 0": [*DEMO, "--cost-limit", "0", "--out", "{new}"],
    "demo seed -1": [*DEMO, "--seed=-1", "--out", "{new}"],
    "demo unknown task": [*DEMO, "--task", "NoSuchTask", "--out", "{new}"],
    "demo out is a file": [*DEMO, "--out", "{data}"],
    "demo out unwritable": [*DEMO, "--out", UNWRITABLE],
    # bench
    "bench unknown experiment": ["bench", "table9", "--cache", "{new}"],
    "bench workers 0": ["bench", "fig5", "--workers", "0", "--cache", "{new}"],
    "bench seeds 0": ["bench", "fig5", "--seeds", "0", "--cache", "{new}"],
    "bench steps 0": ["bench", "fig5", "--steps", "0", "--cache", "{new}"],
    "bench episodes 0": ["bench", "fig5", "--episodes", "0", "--cache", "{new}"],
    "bench collect-steps 0": ["bench", "fig5", "--collect-steps", "0", "--cache", "{new}"],
    "bench scale": ["bench", "fig5", "--scale", "huge", "--cache", "{new}"],
    "bench backend": ["bench", "fig5", "--backend", "mpi", "--cache", "{new}"],
    "bench device": ["bench", "fig5", "--device", "tpu", "--cache", "{new}"],
    "bench precision": ["bench", "fig5", "--precision", "fp16", "--cache", "{new}"],
    "bench unknown task": ["bench", "fig5", "--task", "NoSuchTask", "--cache", "{new}"],
    "bench cache is a file": ["bench", "fig5", "--cache", "{data}"],
    "bench gpus-per-job -1": ["bench", "fig5", "--gpus-per-job=-1", "--cache", "{new}"],
    "bench data of another task": ["bench", "table1", "--data", "BallRun={data}", "--cache", "{new}"],
    # more numeric edges: huge, negative, nan and inf on every command, found beyond issue 14's list
    "collect steps -1": ["collect", "BallCircle", "--steps=-1", "--cost-limit", "20", "--out", "{new}.h5"],
    "collect seed huge": [*COLLECT, "--seed", str(2**40), "--out", "{new}.h5"],
    "collect n-envs huge": [*COLLECT, "--n-envs", "100000", "--rollout-steps", "100000", "--out", "{new}.h5"],
    "collect batch-size -1": [*COLLECT, "--batch-size=-1", "--out", "{new}.h5"],
    "collect lr 0": [*COLLECT, "--lr", "0", "--out", "{new}.h5"],
    "collect rollout not a multiple": [*COLLECT, "--n-envs", "2", "--rollout-steps", "2047", "--out", "{new}.h5"],
    "collect schedule nan stage": ["collect", "BallCircle", "--steps", "2048", "--cost-limit-schedule", "80,nan",
                                   "--out", "{new}.h5"],
    "collect cost limit huge": ["collect", "BallCircle", "--steps", "2048", "--cost-limit", "1e400", "--out", "{new}.h5"],
    "collect limit and schedule": [*COLLECT, "--cost-limit-schedule", "80,20", "--out", "{new}.h5"],
    "train seed huge": [*TRAIN, "--seed", str(2**40), "--out", "{new}.zip"],
    "train threads -1": [*TRAIN, "--threads=-1", "--out", "{new}.zip"],
    "train gamma nan": [*TRAIN, "--param", "gamma=nan", "--out", "{new}.zip"],
    "train batch_size 2.5": [*TRAIN, "--param", "batch_size=2.5", "--out", "{new}.zip"],
    "train batch_size true": [*TRAIN, "--param", "batch_size=true", "--out", "{new}.zip"],
    "train learning_rate inf": [*TRAIN, "--param", "learning_rate=inf", "--out", "{new}.zip"],
    "train learning_rate lin_0": [*TRAIN, "--param", "learning_rate=lin_0", "--out", "{new}.zip"],
    "train learning_rate lin_abc": [*TRAIN, "--param", "learning_rate=lin_abc", "--out", "{new}.zip"],
    "train bcq pid negative": ["train", "--algo", "bcq-lag", "--data", "{data}", "--steps", "2", "--param",
                               "pid=[0.1,-1,0]", "--out", "{new}.zip"],
    "train bcq tau 2": ["train", "--algo", "bcq-lag", "--data", "{data}", "--steps", "2", "--param", "tau=2",
                        "--out", "{new}.zip"],
    "train device tpu": [*TRAIN, "--device", "tpu", "--out", "{new}.zip"],
    "train precision fp16": [*TRAIN, "--precision", "fp16", "--out", "{new}.zip"],
    "train cost limit text": [*TRAIN, "--cost-limit", "20,abc", "--out", "{new}.zip"],
    "train out is the weights": [*TRAIN, "--weights", "{weights}", "--out", "{weights}", "--force"],
    "weigh fraction nan": [*WEIGH, "--method", "top10", "--fraction", "nan", "--out", "{new}.h5"],
    "weigh temperature inf": [*WEIGH, "--method", "softmax", "--temperature", "inf", "--out", "{new}.h5"],
    "weigh plot-beta -1": [*WEIGH, "--plot", "{new}.png", "--plot-beta=-1", "--out", "{new}.h5"],
    "weigh plot-beta other method": [*WEIGH, "--method", "safe", "--plot", "{new}.png", "--plot-beta", "0.4",
                                     "--out", "{new}.h5"],
    "weigh plot same as out": [*WEIGH, "--out", "{new}.png", "--plot", "{new}.png"],
    "weigh plot bad suffix": [*WEIGH, "--out", "{new}.h5", "--plot", "{new}.jpg"],
    "eval episodes -1": ["eval", "{model}", "--episodes=-1", "--out", "{new}.json"],
    "eval seeds huge": [*EVAL, "--seeds", str(2**40), "--out", "{new}.json"],
    "eval n-envs huge": [*EVAL, "--n-envs", "100000", "--out", "{new}.json"],
    "eval target-cost -1": [*EVAL, "--target-cost=-1", "--out", "{new}.json"],
    "eval markdown is the out": [*EVAL, "--out", "{new}.json", "--markdown", "{new}.json"],
    "data info cost limit inf": ["data", "info", "{data}", "--cost-limit", "inf"],
    "data info cost limit text": ["data", "info", "{data}", "--cost-limit", "20,abc"],
    "data plot out under a file": ["data", "plot", "{data}", "--out", "{data}/p.png"],
    "demo steps -1": ["demo", "--steps=-1", "--out", "{new}"],
    "demo episodes -1": ["demo", "--episodes=-1", "--out", "{new}"],
    "demo train-steps -5": ["demo", "--train-steps=-5", "--out", "{new}"],
    "demo cost limit nan": [*DEMO, "--cost-limit", "nan", "--out", "{new}"],
    "demo seed huge": [*DEMO, "--seed", str(2**40), "--out", "{new}"],
    "demo out under a file": [*DEMO, "--out", "{data}/demo"],
    "bench workers -1": ["bench", "fig5", "--workers=-1", "--cache", "{new}"],
    "bench gpus-per-job nan": ["bench", "fig5", "--gpus-per-job", "nan", "--cache", "{new}"],
    "bench seeds -1": ["bench", "fig5", "--seeds=-1", "--cache", "{new}"],
    "bench out is a file": ["bench", "fig5", "--out", "{data}", "--cache", "{new}"],
    "plot missing log": ["plot", "{model}", "--out", "{new}.png"],
    "plot cost limit 0": ["plot", "{dir}/logs", "--cost-limit", "0", "--out", "{new}.png"],
    "plot out is a folder": ["plot", "{dir}/logs", "--out", "{folder}"],
    "plot out bad suffix": ["plot", "{dir}/logs", "--out", "{new}.txt"],
    "plot label count": ["plot", "{dir}/logs", "--label", "a", "--label", "b", "--out", "{new}.png"],
    # --task on train and eval (issue 16)
    "train task unknown": [*TRAIN, "--task", "NoSuchTask", "--out", "{new}.zip"],
    "train task other sizes": [*TRAIN, "--task", "DroneCircle", "--out", "{new}.zip"],
    "train task not the file's": [*TRAIN, "--task", "CarCircle", "--out", "{new}.zip"],
    "train data twice": ["train", "{data}", "--data", "{weights}", "--algo", "bc", "--out", "{new}.zip"],
    "train no data": ["train", "--algo", "bc", "--out", "{new}.zip"],
    "eval task unknown": [*EVAL, "--task", "NoSuchTask", "--out", "{new}.json"],
    "eval task other sizes": [*EVAL, "--task", "DroneCircle", "--out", "{new}.json"],
    "eval device tpu": [*EVAL, "--device", "tpu", "--out", "{new}.json"],
    # Minari export / import
    "export-minari id exists": ["data", "export-minari", "{data}", "--id", "diam/x-v0", "--root", "{minari}"],
    "export-minari bad id": ["data", "export-minari", "{data}", "--id", "no version", "--root", "{new}"],
    "export-minari missing data": ["data", "export-minari", "{new}.h5", "--id", "diam/y-v0", "--root", "{new}"],
    "export-minari root is a file": ["data", "export-minari", "{data}", "--id", "diam/y-v0", "--root", "{data}"],
    "import-minari missing source": ["data", "import-minari", "diam/nothing-v0", "--root", "{minari}", "--out", "{new}.h5"],
    "import-minari out exists": ["data", "import-minari", "diam/x-v0", "--root", "{minari}", "--out", "{data}"],
    "import-minari out not h5": ["data", "import-minari", "diam/x-v0", "--root", "{minari}", "--out", "{new}.csv"],
    "import-minari no costs": ["data", "import-minari", "diam/nocost-v0", "--root", "{minari}", "--out", "{new}.h5"],
    # one spelling per concept: the new spellings and the kept aliases refuse the same values
    "collect threads 0": [*COLLECT, "--threads", "0", "--out", "{new}.h5"],
    "collect device tpu": [*COLLECT, "--device", "tpu", "--out", "{new}.h5"],
    "collect log-dir is a file": [*COLLECT, "--log-dir", "{garbage}", "--out", "{new}.h5"],
    "collect log-dir unwritable": [*COLLECT, "--log-dir", UNWRITABLE, "--out", "{new}.h5"],
    "collect -c 0": ["collect", "BallCircle", "--steps", "2048", "-c", "0", "-o", "{new}.h5"],
    "train -c nan": [*TRAIN, "-c", "nan", "-o", "{new}.zip"],
    "train positional missing data": ["train", "{new}.h5", "--algo", "bc", "--out", "{new}.zip"],
    "weigh data twice": ["weigh", "{data}", "--data", "{weights}", "-c", "20", "--out", "{new}.h5"],
    "weigh no data": ["weigh", "-c", "20", "--out", "{new}.h5"],
    "weigh --data missing": ["weigh", "--data", "{new}.h5", "-c", "20", "--out", "{new}.h5"],
    "data plot two threshold sets": ["data", "plot", "{data}", "-c", "20", "-c", "30", "--out", "{new}.png"],
    "data info no data": ["data", "info"],
    "tasks unknown family --json": ["tasks", "--family", "nope", "--json"],
    "demo device tpu": [*DEMO, "--device", "tpu", "--out", "{new}"],
    "plot -c nan": ["plot", "{dir}/logs", "-c", "nan", "--out", "{new}.png"],
    # --out through a symbolic link or onto a device or pipe: refused, even with --force (the link's
    # target here is the input dataset, which a write through it would change)
    "collect out is a symlink": [*COLLECT, "--force", "--out", "{link}"],
    "weigh out is a symlink": [*WEIGH, "--force", "--out", "{link}"],
    "train out is a symlink": [*TRAIN, "--force", "--out", "{link_zip}"],
    "data filter out is a fifo": ["data", "filter", "{data}", "--bins", "4", "--max-per-bin", "2", "-c", "20", "--force",
                                  "--out", "{fifo}"],
    "data merge out is a symlink": ["data", "merge", "{data}", "{data}", "--force", "--out", "{link}"],
    # crafted HDF5 attributes and shapes (issue 36): each a traceback before
    "data info n_complete text": ["data", "info", "{attr_n_text}"],
    "train n_complete nan": [*TRAIN[:4], "{attr_n_nan}", *TRAIN[5:], "--out", "{new}.zip"],
    "collect resume n_complete a list": [*COLLECT, "--resume", "--out", "{attr_n_list}"],
    "data info n_complete 5.5": ["data", "info", "{attr_n_half}"],
    "data info cost names a number": ["data", "info", "{attr_names_int}"],
    "weigh cost names numbers": ["weigh", "{attr_names_ints}", "-c", "20", "--out", "{new}.h5"],
    "train env id a number": [*TRAIN[:4], "{attr_env_int}", *TRAIN[5:], "--out", "{new}.zip"],
    "data info attribute not utf-8": ["data", "info", "{attr_bad_utf8}"],
    "collect resume attribute nested too deep": [*COLLECT, "--resume", "--out", "{attr_nested}"],
    "collect resume runs of numbers": [*COLLECT, "--resume", "--out", "{attr_runs_ints}"],
    "collect resume runs first_row text": [*COLLECT, "--resume", "--out", "{attr_runs_text_row}"],
    "collect resume runs first_row past the rows": [*COLLECT, "--resume", "--out", "{attr_runs_far_row}"],
    "data info declares 10^11 rows": ["data", "info", "{huge}"],
    # crafted model files and targets that overflow (issue 36)
    "eval model with NaN weights": ["eval", "{model_nan}", "--episodes", "1", "--out", "{new}.json"],
    "eval model cost names a number": ["eval", "{model_names_int}", "--episodes", "1", "--out", "{new}.json"],
    "eval model train_info a list": ["eval", "{model_info_list}", "--episodes", "1", "--out", "{new}.json"],
    # crafted Minari datasets (issue 36)
    "import-minari costs as text": ["data", "import-minari", "diam/textcost-v0", "--root", "{minari}", "--out", "{new}.h5"],
    "import-minari short actions": ["data", "import-minari", "diam/shortact-v0", "--root", "{minari}", "--out", "{new}.h5"],
    "import-minari episode missing": ["data", "import-minari", "diam/noep-v0", "--root", "{minari}", "--out", "{new}.h5"],
    "import-minari cost names a number": ["data", "import-minari", "diam/names-v0", "--root", "{minari}", "--out", "{new}.h5"],
    "import-minari cost limits text": ["data", "import-minari", "diam/limits-v0", "--root", "{minari}", "--out", "{new}.h5"],
    "export-minari another task's sizes": ["data", "export-minari", "{drone_tagged}", "--id", "diam/z-v0", "--root", "{minari}"],
    "export-minari force onto a symlinked id": ["data", "export-minari", "{data}", "--id", "diam/linked-v0", "--root",
                                                "{minari}", "--force"],
    "export-minari root missing, export refused": ["data", "export-minari", "{drone_tagged}", "--id", "diam/z-v0",
                                                   "--root", "{new}/minari"],
    "plot two runs' lines interleaved": ["plot", "{interleaved}", "--out", "{new}.png"],
    "eval cdt target-return 1e308": ["eval", "{cdt}", "--episodes", "1", "--target-return", "1e308", "--out", "{new}.json"],
    # a rate whose first Adam step (10x the rate) is past float32: a RuntimeError traceback (issue 36)
    "train learning_rate 1e38": [*TRAIN, "--param", "learning_rate=1e38", "--steps", "4", "--out", "{new}.zip"],
    "train learning_rate lin_1e308 at 4 steps": [*TRAIN, "--param", "learning_rate=lin_1e308", "--steps", "4",
                                                 "--out", "{new}.zip"],
    "train coptidice critic rate 1e38": ["train", "--algo", "coptidice", "--data", "{data}", "--steps", "2", "--param",
                                         "critic_learning_rate=1e38", "--out", "{new}.zip"],
    "collect lr 1e38": [*COLLECT, "--lr", "1e38", "--out", "{new}.h5"],
    "train batch_size 1e12": [*TRAIN, "--param", "batch_size=1e12", "--out", "{new}.zip"],
    "train cdt batch_size 1e12": ["train", "--algo", "cdt", "--data", "{data}", "--steps", "2", "--param",
                                  "batch_size=1e12", "--out", "{new}.zip"],
    # a train that fails leaves no <out>_logs or <out>_checkpoints of its own (issue 36)
    "train learning_rate 1e30 diverges": [*TRAIN, "--param", "learning_rate=1e30", "--out", "{new}.zip"],
    "train learning_rate lin_1e308": [*TRAIN, "--param", "learning_rate=lin_1e308", "--out", "{new}.zip"],
    "train diverges with checkpoints": [*TRAIN[:10], "1", "--no-progress", "--param", "learning_rate=1e30",
                                        "--out", "{new}.zip"],
}


def _tree(root: Path) -> dict[str, tuple[int, float]]:
    """Every entry under ``root`` (hidden temp files included) with its size and mtime."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            st = p.lstat()
            out[str(p.relative_to(root))] = (st.st_size if p.is_file() else -1, st.st_mtime)
    return out


def _crafted_minari(root: Path, ds) -> None:
    """Minari datasets each damaged in one way: text costs, 3 actions short, an episode the
    metadata lists but the file lacks, cost names a number, cost limits text."""
    import json

    import h5py

    from diam.datasets.minari_io import export_minari

    def text_costs(ep):
        n = ep["infos"]["costs"].shape[0]
        del ep["infos"]["costs"], ep["infos"]["cost"]
        ep["infos"]["cost"] = np.array([b"x"] * n)

    def short_actions(ep):
        actions = ep["actions"][:]
        del ep["actions"]
        ep["actions"] = actions[:-3]

    for name, episode_edit, meta_edit in [
        ("textcost", text_costs, None), ("shortact", short_actions, None), ("noep", lambda ep: ep.file.__delitem__(ep.name), None),
        ("names", None, {"diam_cost_names": 5}), ("limits", None, {"diam_cost_limits": "x"}),
    ]:
        folder = export_minari(ds, f"diam/{name}-v0", root=root) / "data"
        if episode_edit:
            with h5py.File(folder / "main_data.hdf5", "a") as f:
                for ep in list(f):
                    episode_edit(f[ep])
        if meta_edit:
            meta = json.loads((folder / "metadata.json").read_text())
            (folder / "metadata.json").write_text(json.dumps({**meta, **meta_edit}))


def _crafted_models(d: Path) -> None:
    """Copies of model.zip with damaged metadata or NaN weights, and a 2-step CDT."""
    import io
    import json
    import zipfile

    import torch

    def rewrite(name, change):
        with zipfile.ZipFile(d / "model.zip") as zf:
            entries = {n: zf.read(n) for n in zf.namelist()}
        change(entries)
        with zipfile.ZipFile(d / f"{name}.zip", "w") as zf:
            for n, blob in entries.items():
                zf.writestr(n, blob)

    def meta(**edit):
        def change(entries):
            m = json.loads(entries["diam.json"])
            m["attributes"].update(edit)
            entries["diam.json"] = json.dumps(m).encode()
        return change

    def nan_weights(entries):
        sd = torch.load(io.BytesIO(entries["policy.pth"]), weights_only=True)
        buf = io.BytesIO()
        torch.save({k: t * float("nan") if t.is_floating_point() else t for k, t in sd.items()}, buf)
        entries["policy.pth"] = buf.getvalue()

    rewrite("model_nan", nan_weights)
    rewrite("model_names_int", meta(cost_names=5))
    rewrite("model_info_list", meta(train_info=[1]))
    res = CliRunner().invoke(app, ["train", "--algo", "cdt", "--data", str(d / "data.h5"), "--steps", "2", "--eval-freq",
                                   "-1", "--checkpoint-freq", "-1", "--no-progress", "--log-dir", str(d / "cdt_logs"),
                                   "--out", str(d / "cdt.zip")])
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    ds = make_ball_dataset(n_episodes=12)
    save_dataset(d / "data.h5", ds)
    save_weights(d / "w.h5", np.ones(Trajectories.from_dataset(ds).n), ds, {"method": "vanilla"})
    (d / "garbage.bin").write_bytes(b"\x89HDF\r\n not really a file" * 10)
    (d / "folder").mkdir()
    res = CliRunner().invoke(app, ["train", "--algo", "bc", "--data", str(d / "data.h5"), "--steps", "2",
                                   "--eval-freq", "-1", "--checkpoint-freq", "-1", "--no-progress",
                                   "--log-dir", str(d / "logs"), "--out", str(d / "model.zip")])
    assert res.exit_code == 0, res.output
    from diam.datasets.minari_io import export_minari
    from tests.test_minari_d4rl import consistent_dataset

    export_minari(consistent_dataset(1, "diam/BallCircle-v0"), "diam/x-v0", root=d / "minari")
    nocost = export_minari(consistent_dataset(1, "diam/BallCircle-v0"), "diam/nocost-v0", root=d / "minari")
    import h5py

    with h5py.File(nocost / "data" / "main_data.hdf5", "a") as f:
        for name in f:
            del f[name]["infos"]["costs"], f[name]["infos"]["cost"]
    _crafted_minari(d / "minari", consistent_dataset(1, "diam/BallCircle-v0"))
    drone = make_ball_dataset(n_episodes=3)
    drone.attrs["env_id"] = "diam/DroneCircle-v0"  # 8-dimensional data tagged with an 18-dimensional task
    save_dataset(d / "drone_tagged.h5", drone)
    (d / "elsewhere").mkdir()
    (d / "minari" / "diam" / "linked-v0").symlink_to(d / "elsewhere")
    # A collect file whose n_complete counts 3,000 rows more than it holds (resume would splice zeros).
    from diam.datasets.format import _encode_attr

    save_dataset(d / "overcount.h5", ds)
    with h5py.File(d / "overcount.h5", "a") as f:
        f.attrs["n_complete"] = f["rewards"].shape[0] + 3000
        f.attrs["runs"] = _encode_attr([{}])
    crafted = {
        "attr_n_text": {"n_complete": "abc"}, "attr_n_nan": {"n_complete": np.nan}, "attr_n_list": {"n_complete": "[1, 2]"},
        "attr_n_half": {"n_complete": 5.5}, "attr_names_int": {"cost_names": 5}, "attr_names_ints": {"cost_names": "[1]"},
        "attr_env_int": {"env_id": 5}, "attr_bad_utf8": {"env_id": np.bytes_(b"\xff\xfe")},
        "attr_nested": {"runs": "[" * 100_000 + "]" * 100_000}, "attr_runs_ints": {"runs": "[1, 2]"},
        "attr_runs_text_row": {"runs": '[{"end": "running", "first_row": "x"}]'},
        "attr_runs_far_row": {"runs": '[{"end": "running", "first_row": 1000000000}]'},
    }
    for name, attrs in crafted.items():
        save_dataset(d / f"{name}.h5", ds)
        with h5py.File(d / f"{name}.h5", "a") as f:
            f.attrs.update(attrs)
    # 10^11 rows declared in a few KB (chunks never written read as zeros): MemoryError before
    with h5py.File(d / "huge.h5", "w") as f:
        for key, tail in [("observations", (8,)), ("next_observations", (8,)), ("actions", (2,)), ("rewards", ()),
                          ("costs", ()), ("terminals", ()), ("timeouts", ())]:
            f.create_dataset(key, shape=(10**11, *tail), dtype=bool if key in ("terminals", "timeouts") else "f4",
                             chunks=(1024, *tail))
    _crafted_models(d)
    # progress.csv of two trains writing one log folder: another header and longer rows mid-file
    (d / "interleaved").mkdir()
    (d / "interleaved" / "progress.csv").write_text("time/total_timesteps,rollout/ep_rew_mean\n100,1.0\n"
                                                    "time/total_timesteps,train/loss\n200,3.0,4.0,5.0\n")
    (d / "link.h5").symlink_to(d / "data.h5")
    (d / "link.zip").symlink_to(d / "model.zip")
    os.mkfifo(d / "fifo.h5")
    return {**{name: d / f"{name}.h5" for name in crafted}, **{m: d / f"{m}.zip" for m in ("model_nan", "model_names_int", "model_info_list", "cdt")}, "huge": d / "huge.h5", "drone_tagged": d / "drone_tagged.h5", "interleaved": d / "interleaved", "link": d / "link.h5", "link_zip": d / "link.zip", "fifo": d / "fifo.h5",
            "overcount": d / "overcount.h5", "dir": d, "minari": d / "minari", "data": d / "data.h5", "weights": d / "w.h5", "model": d / "model.zip",
            "garbage": d / "garbage.bin", "folder": d / "folder", "new": d / "not_there_yet"}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_and_writes_nothing(case, files):
    args = [a.format(**{k: str(v) for k, v in files.items()}) for a in CASES[case]]
    before = _tree(files["dir"])
    data_bytes = files["data"].read_bytes()
    result = CliRunner().invoke(app, args)
    stderr = result.stderr
    assert "Traceback" not in result.output + stderr, f"{case}: traceback\n{result.output}{stderr}"
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        f"{case}: {type(result.exception).__name__}: {result.exception}"
    )
    assert result.exit_code == 1, f"{case}: exit {result.exit_code}\n{result.output}{stderr}"
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, f"{case}: expected one error line, got\n{stderr}"
    assert _tree(files["dir"]) == before, f"{case}: the refused command changed the folder"
    assert files["data"].read_bytes() == data_bytes, f"{case}: the input dataset was modified"


def test_a_failed_train_removes_only_the_log_folders_it_made(files, tmp_path):
    """--log-dir on another disk, its parents missing: a diverged train removes what it made, up to
    the outermost new parent; a log folder that was there before stays, with what it held."""
    shm = Path("/dev/shm")
    root = shm if shm.is_dir() and os.access(shm, os.W_OK) else tmp_path
    made = Path(root) / f"diam-test-{os.getpid()}"
    kept = tmp_path / "kept_logs"
    kept.mkdir()
    (kept / "note.txt").write_text("mine")
    diverging = [*TRAIN[:4], str(files["data"]), *TRAIN[5:], "--param", "learning_rate=1e30"]
    try:
        for log_dir in (made / "a" / "b", kept):
            result = CliRunner().invoke(app, [*diverging, "--log-dir", str(log_dir), "--out", str(tmp_path / "m.zip")])
            assert result.exit_code == 1 and "training diverged" in result.stderr, result.output
        assert not made.exists()
    finally:
        shutil.rmtree(made, ignore_errors=True)
    assert (kept / "note.txt").read_text() == "mine"
    assert not (tmp_path / "m.zip").exists()
