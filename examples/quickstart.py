# %% [markdown]
# # trafficval quickstart: real drivers, level-k models, one figure
#
# Ingest NGSIM trajectories into decision steps, test every driver's actions against the
# level-k models, and draw what came out, on the real US-101 scenes bundled with the
# tests (`tests/data/ngsim`, described in `tests/data/README.md`). A percent-script: run
# it cell by cell in VS Code, Spyder or Jupyter (`jupytext --to notebook`), or whole with
# `python examples/quickstart.py` from the repository's root.

# %%
from pathlib import Path

import matplotlib.pyplot as plt

import trafficval as tv
from trafficval.spaces import ACTION_NAMES, Distance

ROOT = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
SCENES = ROOT / "tests" / "data" / "ngsim" / "us101_commonroad_scenes.txt.gz"

# %% [markdown]
# ## 1. Ingest
#
# One row per driver per 1 s decision step: the state (the five neighbours' distance and
# motion classes, the lane position) and the action over the step (maintain, (hard)
# accelerate, (hard) decelerate, move left / right). The summary says what was kept and
# what was left out (partial steps, the ramps, slots censored by the scene's end).

# %%
steps = tv.build_steps(SCENES)
print(steps)
for name, value in steps.summary.rows():
    print(f"  {name:<40} {value}")
steps.table.head()

# %% [markdown]
# ## 2. Models
#
# Level-1..3 drivers learned in the simulator (`tv.train_levels`, ~2 minutes with the
# default settings; a `trafficval.toml` in the working folder changes them, as it does
# for every command). A folder trained before is used as it is.

# %%
POLICIES = Path("policies")
if not POLICIES.is_dir():
    tv.train_levels(POLICIES)

# %% [markdown]
# ## 3. Validate
#
# Each driver's action counts in each visited state against each level's policy and
# the uniform baseline, by the exact discrete Kolmogorov-Smirnov test (alpha 0.05), at
# n_limit 1, 3 and 5 (a state counts once the driver visited it that often). `headline`
# holds, per n_limit and model, the drivers compared and the mean percentage of their
# compared states the model is not rejected in. (`tv.run` tests against each level's
# *observable* model instead, what an NGSIM recording shows of it: see the README.)

# %%
res = tv.validate(steps, POLICIES)
headline = res.headline[res.headline["set"] == "all"]
headline[["n_limit", "model", "drivers", "compared_states", "mean_pct"]]

# %% [markdown]
# ## 4. A figure
#
# Left: what the drivers did, by the distance class of the car in front. Right: the
# share of compared states each model is not rejected in, per n_limit (with few steps
# per driver, almost nothing is rejected at n_limit 1: the uniform baseline shows how
# little that says).

# %%
actions = steps.table.groupby("front_distance")["action"].value_counts(normalize=True).unstack()
actions.index = [Distance(int(d)).name.lower() for d in actions.index]
actions.columns = [ACTION_NAMES[int(a)] for a in actions.columns]
modelled = headline.pivot_table(
    index="model", columns="n_limit", values="mean_pct", observed=True
).add_prefix("n_limit ")

fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
(100 * actions).plot.bar(stacked=True, ax=left, rot=0, width=0.7)
left.set(xlabel="car in front", ylabel="% of decision steps", title="What the drivers did")
left.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.15))
modelled.plot.bar(ax=right, rot=20, ylim=(0, 105))
right.set(xlabel="", ylabel="mean % of compared states modelled", title="The models")
right.legend(fontsize=7)
fig.savefig("quickstart.png", dpi=100)
print("wrote quickstart.png")
