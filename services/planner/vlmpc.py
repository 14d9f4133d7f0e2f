"""VLMPC (paper §3, Algorithm 1) and its ablations, registered as planners by name.

One ``step``: φs, φC, φD on O_t (concurrently) → μ_t (Eqs. 1-3) → N×T candidates → one batched
prediction (Eq. 7, or the sim's oracle rollout) → pixel cost (Eq. 8) and VLM-assisted cost on the
tracked boxes (Eqs. 11-12) → switcher (Eq. 15) → argmin → first action; μ_sub for the next step
from the rest of the *best* sequence.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch

from services.common.gateway_api import (
    DirectionRequest,
    LocalizeRequest,
    LocalizeResult,
    SwitchRequest,
)
from services.common.geometry import Camera
from services.common.schemas import Box
from services.planner import conditional_sampling as cs
from services.planner import grip_cost, mess_cost
from services.planner import world_cost as wc
from services.planner.base import EpisodeContext, StepDecision, register_planner
from services.planner.decision import decision_record
from services.planner.deps import DependencyError, call
from services.planner.pixel_cost import pixel_cost
from services.planner.selection import select
from services.planner.settings import PlannerSettings
from services.planner.switcher import switch_costs
from services.planner.tracker import TrackerConfig, box_colours, centres, track_boxes
from services.planner.vlm_cost import vlm_cost

VOCABULARY = Path(__file__).resolve().parents[1] / "common" / "vocabulary.json"


@dataclass(frozen=True)
class Variant:
    """What an ablation changes (paper §5.4): the sampling mean, the costs, the predictor."""

    mean: Literal["vlm", "zero"] = "vlm"
    costs: Literal["switch", "pixel", "vlm"] = "switch"
    predictor: Literal["model", "oracle"] = "model"
    look_ahead: bool = True  # False: execute μ_t as is (no candidates, prediction or cost)


VARIANTS: dict[str, Variant] = {
    "vlmpc": Variant(),
    "vlmpc-prior": Variant(look_ahead=False),  # VLMPC's own baseline: the sampler's mean
    "vlmpc-rs": Variant(mean="zero"),  # random sampling: μ = 0
    "vlmpc-pd": Variant(costs="pixel"),  # pixel distance cost only
    "vlmpc-vs": Variant(costs="vlm"),  # VLM-assisted cost only
    "vlmpc-oracle": Variant(predictor="oracle"),  # sim rollouts instead of DMVFN-Act
}


@functools.cache
def _colour_table() -> dict[str, tuple[float, float, float]]:
    classes = json.loads(VOCABULARY.read_text())["classes"]
    rgb = {key: tuple(float(c) for c in cls["rgb"]) for key, cls in classes.items()}
    # a class's own name first: "block" is the green block, not the cube it is a synonym of
    table: dict[str, tuple[float, float, float]] = {}
    for key in classes:
        for name in (key, key.replace("_", " ")):
            table.setdefault(name.lower(), rgb[key])  # type: ignore[arg-type]
    for key, cls in classes.items():
        for name in cls.get("synonyms", []):
            table.setdefault(name.lower(), rgb[key])  # type: ignore[arg-type]
    return table


def label_colour(label: str) -> tuple[float, float, float] | None:
    """The vocabulary's flat colour of a box label (class key or synonym), if it names one."""
    return _colour_table().get(label.strip().lower())


GRASP_WIDTH_M = 0.004  # closed fingers held apart by more than this are holding something


def holding(gripper_closed: bool, gripper_width_m: float) -> bool:
    """Proprioception only: the gripper was told to close but its fingers are kept apart."""
    return gripper_closed and gripper_width_m > GRASP_WIDTH_M


def resize_rgb(img: np.ndarray, size: int) -> np.ndarray:
    if img.shape[:2] == (size, size):
        return img
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def scale_box(box: Box, sx: float, sy: float) -> list[float]:
    """A box to a resized image's pixels (pixel centres at integers on both images)."""
    return [(box.x1 + 0.5) * sx - 0.5, (box.y1 + 0.5) * sy - 0.5,
            (box.x2 + 0.5) * sx - 0.5, (box.y2 + 0.5) * sy - 0.5]  # fmt: skip


def remember_sub_goal(loc: LocalizeResult, state: dict[str, Any]) -> tuple[LocalizeResult, bool]:
    """φC's answer with an occluded sub-goal filled in from the last step it was seen in.

    The gripper hides the object it is about to grasp; the object has not moved because it was
    hidden, so its last box stands in (same sub-goal name only). Returns (result, remembered).
    """
    last = state.get("last_sub_goal")
    if loc.sub_goal is not None:
        state["last_sub_goal"] = {"name": loc.sub_goal_name, "box": loc.sub_goal.model_dump()}
        return loc, False
    if last is not None and last["name"] == loc.sub_goal_name:
        return loc.model_copy(update={"sub_goal": Box.model_validate(last["box"])}), True
    return loc, False


def surveyed_sub_goal(
    loc: LocalizeResult, state: dict[str, Any]
) -> tuple[LocalizeResult, float | None]:
    """φC's answer with a sub-goal not seen yet filled in from the survey of O_0 (settings.survey).

    Returns (result, the box's surface height on O_0, or None where nothing was filled in): the
    box's pixels on O_t show what hides it, so its height is O_0's.
    """
    seen = (state.get("survey") or {}).get(loc.sub_goal_name)
    if loc.sub_goal is not None or seen is None:
        return loc, None
    return loc.model_copy(update={"sub_goal": Box.model_validate(seen["box"])}), seen["z"]


def recalled_points(state: dict[str, Any], camera: Camera) -> dict[str, list[float]]:
    """The survey's sub-goals as world points: each O_0 box centre lifted to its surface
    height (settings.recall); empty before the survey."""
    seen = state.get("survey") or {}
    out: dict[str, list[float]] = {}
    for name, rec in seen.items():
        b = rec["box"]
        uv = torch.tensor([(b["x1"] + b["x2"]) / 2, (b["y1"] + b["y2"]) / 2])
        point = wc.lift(camera, uv, torch.tensor(float(rec["z"])))
        out[name] = [round(float(v), 4) for v in point]
    return out


SETTLING_VERBS = ("place", "push")


def remember_progress(loc: LocalizeResult, state: dict[str, Any]) -> None:
    """Once φC moves past a place or push, that sub-task stays achieved (sent back as
    ``achieved``): an object it put down may later hide behind the gripper, and without this
    a stateless φC would send the robot back to pick it up again."""
    last = state.get("last_subtask")
    if last is not None and loc.subtask_index > last["index"] and last["verb"] in SETTLING_VERBS:
        state["settled_upto"] = max(int(state.get("settled_upto", -1)), int(last["index"]))
    if loc.subtask is not None:
        state["last_subtask"] = {"index": loc.subtask_index, "verb": loc.subtask.verb}


def _r(x: torch.Tensor | np.ndarray, nd: int = 5) -> Any:
    return np.round(np.asarray(x, dtype=np.float64), nd).tolist()


class VLMPC:
    def __init__(self, settings: PlannerSettings, variant: Variant, name: str) -> None:
        self.settings = settings
        self.variant = variant
        self.name = name

    def sampling_config(self) -> cs.SamplingConfig:
        s = self.settings
        rs = self.variant.mean == "zero"
        sigma_m = s.sigma_m
        if rs:  # no direction to spread around: step as far as one would (docs/planner.md,
            # "vlmpc-rs's spread"; w_m / 4 reaches no sub-goal within the step limit)
            sigma_m = s.w_m if s.rs_sigma_m is None else s.rs_sigma_m
        return cs.SamplingConfig(
            num_samples=s.num_samples,
            horizon=s.horizon,
            sigma=(sigma_m, sigma_m, sigma_m, s.sigma_r, s.sigma_r, s.sigma_r),
            max_step_m=s.max_step_m,
            max_rot_rad=s.max_rot_rad,
            noise=s.noise,
            beta=s.noise_beta,
            gripper="bernoulli" if rs else s.gripper_sampling,
            gripper_flip_p=s.gripper_flip_p,
            include_mean=s.include_mean_candidate and not rs,
        )

    def candidate_config(self) -> cs.SamplingConfig:
        """What is sampled this step: N candidates, or μ_t alone without looking ahead."""
        cfg = self.sampling_config()
        if self.variant.look_ahead:
            return cfg
        return dataclasses.replace(cfg, num_samples=1, include_mean=True)

    def _request_fields(self, ctx: EpisodeContext) -> dict[str, Any]:
        """What every prompt is sent: O_t with its depth and camera, G ∨ L, the robot's state
        (and, with ``recall``, where the survey saw each sub-goal)."""
        obs, task = ctx.observation, ctx.task
        settled = ctx.state.get("settled_upto")
        recalled = recalled_points(ctx.state, ctx.camera) if self.settings.recall else {}
        return {
            "recalled": recalled,
            "image": obs.rgb,
            "instruction": task.instruction,
            "goal_image": task.goal_image,
            "task": task.task,
            "depth": obs.depth,
            "intrinsics": obs.intrinsics,
            "world_T_cam": obs.world_T_cam,
            "achieved": [
                {
                    "grasped": holding(obs.gripper_closed, obs.gripper_width_m),
                    "gripper_closed": obs.gripper_closed,
                    **{
                        f"ee_{axis}_m": round(float(v), 4)
                        for axis, v in zip("xyz", obs.ee_pose.position_m, strict=True)
                    },
                },
                *([str(settled)] if settled is not None else []),
            ],
        }

    async def _ask_vlm(self, ctx: EpisodeContext, timings: dict[str, float]) -> dict[str, Any]:
        """φs, φC and φD on O_t, concurrently; only those this variant uses."""
        gw, common = ctx.clients.gateway, self._request_fields(ctx)
        jobs: dict[str, Any] = {}
        if self.variant.mean == "vlm":
            jobs["direction"] = gw.direction(DirectionRequest(**common))
        if self.variant.costs != "pixel":
            jobs["localize"] = gw.localize(LocalizeRequest(**common))
        if self.variant.costs == "switch" and ctx.goal is not None:
            jobs["switch"] = gw.switch(SwitchRequest(**common))
        t0 = time.perf_counter()
        names = list(jobs)
        answers = await asyncio.gather(*(call(f"gateway.{n}", jobs[n], timings) for n in names))
        timings["gateway_ms"] = (time.perf_counter() - t0) * 1000.0
        return dict(zip(names, answers, strict=True))

    async def _survey(
        self, ctx: EpisodeContext, loc: LocalizeResult, timings: dict[str, float]
    ) -> dict[str, dict[str, Any]]:
        """Every sub-task's sub-goal on this (the first) observation, by name: its box and its
        surface height. One φC call per other sub-task, concurrently (settings.survey)."""
        common, gw = self._request_fields(ctx), ctx.clients.gateway
        others = [i for i in range(loc.num_subtasks) if i != loc.subtask_index]
        asked = [gw.localize(LocalizeRequest(**common, subtask_index=i)) for i in others]
        t0 = time.perf_counter()
        answers = [a.result for a in await asyncio.gather(*(call("gateway", q) for q in asked))]
        timings["gateway.survey_ms"] = (time.perf_counter() - t0) * 1000.0
        seen: dict[str, dict[str, Any]] = {}
        for r in (loc, *answers):
            b = r.sub_goal
            if b is None or not r.sub_goal_name or r.sub_goal_name in seen:
                continue
            z = wc.surface_heights(np.array([[b.x1, b.y1, b.x2, b.y2]]), ctx.depth, ctx.camera)
            if np.isfinite(z[0]):
                seen[r.sub_goal_name] = {"box": b.model_dump(mode="json"), "z": float(z[0])}
        return seen

    async def _predict(
        self, ctx: EpisodeContext, seq: torch.Tensor, o_t: np.ndarray, timings: dict[str, float]
    ) -> np.ndarray:
        size = self.settings.image_size
        actions = seq.numpy().astype(np.float32)
        if self.variant.predictor == "oracle":
            if ctx.env_id is None:
                raise ValueError("vlmpc-oracle needs a sim environment (env_id)")
            frames = await call(
                "sim",
                ctx.clients.sim.rollout(ctx.env_id, actions, width=size, height=size),
                timings,
            )
        else:
            if ctx.clients.predictor is None:
                raise DependencyError("predictor", 503, "no predictor client is configured")
            history = np.stack([resize_rgb(ctx.history.prev_rgb, size), o_t])
            frames = await call(
                "predictor",
                ctx.clients.predictor.predict(history, ctx.history.past_actions, actions),
                timings,
            )
        frames = np.asarray(frames)
        n, t = actions.shape[:2]
        if frames.shape[:2] != (n, t) or frames.shape[-1] != 3:
            raise ValueError(f"predicted frames of shape {frames.shape}, want [{n}, {t}, H, W, 3]")
        if frames.shape[2:4] != (size, size):
            flat = frames.reshape(n * t, *frames.shape[2:])
            frames = np.stack([resize_rgb(f, size) for f in flat]).reshape(n, t, size, size, 3)
        return frames

    def _sampling_mean(
        self, answers: dict[str, Any], ctx: EpisodeContext
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(μ_t, μ_VLM, μ_sub) — Eqs. 1-3, or μ = 0 with a 50/50 gripper for ``-rs``; in
        ``mean_height_verbs`` μ_t is a [T, 7] sequence whose height goes to φC's aim height and
        stays there (:func:`cs.hold_height_path`), else one [7] mean for every step."""
        s = self.settings
        if self.variant.mean == "zero":
            mu = torch.zeros(7)
            mu[cs.GRIPPER] = 0.5
            return mu, torch.zeros(7), None
        direction = torch.tensor(answers["direction"].result.as_list(), dtype=torch.float32)
        mu_v = cs.mu_vlm(direction, s.w_m, s.w_r)
        prev = ctx.state.get("mu_sub")
        mu_sub = torch.tensor(prev, dtype=torch.float32) if prev is not None else None
        mu = cs.blend_mean(mu_v, mu_sub, s.w_vlm, s.w_sub)
        loc = answers["localize"].result if "localize" in answers else None
        aim_z = None if loc is None else self._aim_height(loc, s.mean_height_verbs)
        if aim_z is not None:
            dz = aim_z - float(ctx.observation.ee_pose.position_m[2])
            mu = cs.hold_height_path(mu, dz, s.w_m, s.horizon)
        return mu, mu_v, mu_sub

    @staticmethod
    def _held(named: list[tuple[Box, str]], moved: Box | None, lost: str) -> tuple[int, ...]:
        """The tracked boxes kept where last seen once lost (``tracker_lost``): none, all, or
        those of the object the sub-task moves (``moved``: a block lost over the edge is where
        it went, a button under the fingers where O_t shows it)."""
        if lost == "last_seen":
            return tuple(range(len(named)))
        if lost == "origin" or moved is None:
            return ()
        return tuple(i for i, (_, label) in enumerate(named) if label == moved.label)

    def _vlm_cost(
        self,
        loc: LocalizeResult,
        ctx: EpisodeContext,
        o_t: np.ndarray,
        frames: torch.Tensor,
        seq: torch.Tensor,
        timings: dict[str, float],
        sub_goal_z: float | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Track e_t, s_t, I_t through the predictions (Eq. 11) → (C_VLM [N] (Eq. 12), boxes).
        ``sub_goal_z``: the sub-goal's surface height where O_t's depth does not show it."""
        s, size = self.settings, self.settings.image_size
        assert loc.end_effector is not None and loc.sub_goal is not None
        sx, sy = size / ctx.rgb.shape[1], size / ctx.rgb.shape[0]
        named = [(loc.end_effector, "gripper"), (loc.sub_goal, loc.sub_goal_name)]
        named += [(b, b.label) for b in loc.interference]
        moved = loc.moved if s.w_moved > 0 else None
        if moved is not None:  # tracked last: X, the object the sub-task moves to s
            named.append((moved, moved.label))
        boxes = torch.tensor([scale_box(b, sx, sy) for b, _ in named], dtype=torch.float32)
        colours = [label_colour(lbl) or label_colour(b.label) for b, lbl in named]
        t0 = time.perf_counter()
        cfg = TrackerConfig(
            method=s.tracker,
            window_px=s.tracker_window_px,
            max_px_per_step=s.tracker_max_px_per_step,
            colour_weight=s.tracker_colour_weight,
            stride=s.tracker_stride,
            hold=self._held(named, loc.moved, s.tracker_lost),
        )
        tracked = track_boxes(torch.from_numpy(o_t), frames, boxes, colours, cfg)
        t1 = time.perf_counter()
        c = centres(tracked)  # [K, N, T, 2]: e, s, then the interference objects
        wiping = loc.subtask is not None and loc.subtask.verb == "wipe"
        if wiping and s.mess_fixed:  # the spill where O_t shows it (settings.mess_fixed)
            c[1] = centres(boxes[1]).expand_as(c[1])
        cost, world = None, s.vlm_cost_space == "world"
        if world:
            boxes_full = [b for b, _ in named]
            cost = self._world_cost(
                loc, ctx, boxes_full, c, seq, sx, sy, moved is not None, sub_goal_z
            )
        if cost is None:
            cost, world = self._image_cost(loc, ctx, c, sx, sy, moved is not None), False
        if wiping and world and s.w_sweep > 0:
            cost = cost + s.w_sweep * self._sweep_cost(loc, ctx, seq, colours[1], sub_goal_z)
        if wiping and s.w_wipe > 0:
            first = torch.from_numpy(o_t)  # the vocabulary's colour, else the box's median
            colour = tuple(box_colours(first, boxes[1:2], colours[1:2])[0].tolist())
            left = mess_cost.remaining(first, frames, boxes[1], colour)
            extent = self._extent(loc.sub_goal, ctx, sx, sy, world)
            cost = cost + s.w_wipe * mess_cost.wipe_cost(left, extent)
        timings["tracking_ms"] = (t1 - t0) * 1000.0
        timings["vlm_cost_ms"] = (time.perf_counter() - t1) * 1000.0
        return cost, tracked

    def _sweep_cost(
        self,
        loc: LocalizeResult,
        ctx: EpisodeContext,
        seq: torch.Tensor,
        colour: tuple[float, float, float] | None,
        sub_goal_z: float | None,
    ) -> torch.Tensor:
        """The sweep term (``w_sweep``, services/planner/mess_cost.py) on O_t at its own size:
        Σ_τ (fraction of the spill not yet swept) × its extent, in metres."""
        s, box = self.settings, loc.sub_goal
        assert box is not None
        corners = [[box.x1, box.y1, box.x2, box.y2]]
        z_seen = float(wc.surface_heights(np.array(corners), ctx.depth, ctx.camera)[0])
        z = z_seen if sub_goal_z is None else sub_goal_z
        rgb = torch.from_numpy(np.ascontiguousarray(ctx.rgb))  # the vocabulary's, else the median
        known = tuple(box_colours(rgb, torch.tensor(corners), [colour])[0].tolist())
        points, weights = mess_cost.wet_points(ctx.rgb, box, known, ctx.camera, z)
        height = self._aim_height(loc, s.aim_height_verbs)
        contact = (z if height is None else height) + s.sweep_contact_m
        ee = np.asarray(ctx.observation.ee_pose.position_m, np.float64)
        path = wc.fingertip_path(ee, seq)
        left = mess_cost.swept_left(torch.as_tensor(ee, dtype=torch.float32), path, points,
                                    weights, s.sweep_radius_m, contact)  # fmt: skip
        return mess_cost.wipe_cost(left, self._extent(box, ctx, 1.0, 1.0, True, z_seen))

    @staticmethod
    def _extent(
        box: Box, ctx: EpisodeContext, sx: float, sy: float, world: bool, z: float | None = None
    ) -> float:
        """A box's diagonal in the units of Eq. 12: pixels at image_size, or metres at its
        surface on O_t in world space (``z``: that surface's height, where already known)."""
        x1, y1, x2, y2 = scale_box(box, sx, sy)
        diag = float(np.hypot(x2 - x1, y2 - y1))
        if not world:
            return diag
        if z is None:
            corners = np.array([[box.x1, box.y1, box.x2, box.y2]])
            z = float(wc.surface_heights(corners, ctx.depth, ctx.camera)[0])
        cam = ctx.camera.scaled(sx, sy)
        return diag * wc.metres_per_pixel(cam, VLMPC._surface_centre(box, cam, sx, sy, z))

    @staticmethod
    def _surface_centre(box: Box, cam: Camera, sx: float, sy: float, z: float) -> np.ndarray:
        """A box's centre on O_t lifted to the world at height ``z`` (``cam`` at image_size)."""
        x1, y1, x2, y2 = scale_box(box, sx, sy)
        centre = torch.tensor([(x1 + x2) / 2, (y1 + y2) / 2])
        return wc.lift(cam, centre, torch.tensor(float(z))).numpy()

    def _aiming(self, loc: LocalizeResult) -> bool:
        """Whether Eq. 12 attracts to φC's aim (``vlm_cost_target``) instead of s_t."""
        target = self.settings.vlm_cost_target
        reaching = loc.subtask is not None and loc.subtask.verb == "reach"
        return target == "aim" or (target == "reach_aim" and reaching)

    @staticmethod
    def _aim_height(loc: LocalizeResult, verbs: tuple[str, ...]) -> float | None:
        """The height of φC's aim in a sub-task of ``verbs``: the verbs where Eq. 12 draws the
        fingertips to it (``aim_height_verbs``) or where μ_t steps to it (``mean_height_verbs``)."""
        verb = loc.subtask.verb if loc.subtask is not None else None
        if verb not in verbs:
            return None
        return None if loc.aim_m is None else float(loc.aim_m[2])

    def _image_cost(
        self,
        loc: LocalizeResult,
        ctx: EpisodeContext,
        c: torch.Tensor,
        sx: float,
        sy: float,
        with_moved: bool,
    ) -> torch.Tensor:
        """The paper's Eq. 12 between tracked box centres, in pixels at image_size."""
        s, size = self.settings, self.settings.image_size
        target = c[1]
        if self._aiming(loc) and loc.aim is not None:
            # a fixed image point: where φs's direction heads, not the sub-goal object's centre
            target = torch.tensor([loc.aim[0] * sx, loc.aim[1] * sy]).expand_as(c[1])
        radius = s.interference_radius_px * size / 64.0
        others = c[2:-1] if with_moved else c[2:]
        cost = vlm_cost(c[0], target, others.permute(1, 2, 0, 3), s.interference_weight, radius)
        if with_moved:  # where the object goes, not only the gripper (docs/planner.md)
            dest = c[1]
            if loc.destination_m is not None:
                (u, v), _ = ctx.camera.scaled(sx, sy).project(np.asarray(loc.destination_m))
                dest = torch.tensor([u, v], dtype=torch.float32).expand_as(c[1])
            cost = cost + s.w_moved * vlm_cost(c[-1], dest)
        return cost

    def _world_cost(
        self,
        loc: LocalizeResult,
        ctx: EpisodeContext,
        boxes: list[Box],
        c: torch.Tensor,
        seq: torch.Tensor,
        sx: float,
        sy: float,
        with_moved: bool,
        sub_goal_z: float | None = None,
    ) -> torch.Tensor | None:
        """Eq. 12 between world points (services/planner/world_cost.py): the fingertips'
        commanded path against the tracked objects lifted to their surface heights. None where
        the sub-goal has no valid depth on O_t (the image-space cost is used then). Where
        ``vlm_cost_target`` aims, the attraction is to φC's world aim (``aim_m``) if given; the
        moved-object term measures to φC's ``destination_m`` where it gives one."""
        s, size = self.settings, self.settings.image_size
        full = np.array([[b.x1, b.y1, b.x2, b.y2] for b in boxes[1:]])
        z = wc.surface_heights(full, ctx.depth, ctx.camera)
        if sub_goal_z is not None:  # a surveyed sub-goal: O_t's depth there is what hides it
            z[0] = sub_goal_z
        if not np.isfinite(z[0]):
            return None
        cam = ctx.camera.scaled(sx, sy)
        lifted = [wc.lift(cam, c[k + 1], torch.tensor(float(zk))) for k, zk in enumerate(z)]
        ee = wc.fingertip_path(np.asarray(ctx.observation.ee_pose.position_m), seq)
        last = len(z) - 1 if with_moved else len(z)
        others = [lifted[k] for k in range(1, last) if np.isfinite(z[k])]
        interference = torch.stack(others, dim=2) if others else None
        at_goal = lifted[0][0, 0].numpy()
        radius_m = s.interference_radius_px * size / 64.0 * wc.metres_per_pixel(cam, at_goal)
        target = lifted[0]
        if self._aiming(loc) and loc.aim_m is not None:  # φs's 3-D aim, fixed over τ
            target = torch.tensor(loc.aim_m, dtype=torch.float32).expand_as(lifted[0])
        elif (height := self._aim_height(loc, s.aim_height_verbs)) is not None:
            target = target.clone()  # e.g. over the spill, at the height the towel is held
            target[..., 2] = height
        cost = vlm_cost(ee, target, interference, s.interference_weight, radius_m)
        if with_moved and np.isfinite(z[-1]):
            dest = lifted[0]
            if loc.destination_m is not None:  # no object of the scene: a point, at X's height
                x, y, _ = loc.destination_m
                dest = torch.tensor([x, y, float(z[-1])], dtype=torch.float32).expand_as(dest)
            cost = cost + s.w_moved * vlm_cost(lifted[last], dest)
        if s.w_grip > 0 and grip_cost.is_choice(seq):  # judged on O_t, for every candidate
            goal_m = self._surface_centre(boxes[1], cam, sx, sy, z[0])
            obs = ctx.observation
            verb = loc.subtask.verb if loc.subtask is not None else None
            held = holding(obs.gripper_closed, obs.gripper_width_m)
            want = grip_cost.wanted(verb, np.asarray(obs.ee_pose.position_m), goal_m, held)
            cost = cost + grip_cost.gripper_cost(seq, want, s.w_grip)
        return cost

    async def step(self, ctx: EpisodeContext) -> StepDecision:
        s, timings = self.settings, dict[str, float]()
        t_start = time.perf_counter()
        answers = await self._ask_vlm(ctx, timings)
        t0 = time.perf_counter()
        mu, mu_v, mu_sub = self._sampling_mean(answers, ctx)
        cfg = self.candidate_config()
        seq = cs.sample_sequences(mu, cfg, torch.Generator().manual_seed(ctx.seed))
        timings["sampling_ms"] = (time.perf_counter() - t0) * 1000.0
        o_t = resize_rgb(ctx.rgb, s.image_size)
        frames = None
        if self.variant.look_ahead:
            frames = torch.from_numpy(await self._predict(ctx, seq, o_t, timings))
        # hierarchical cost (§3.3)
        t0 = time.perf_counter()
        c_pixel = None
        pixel = self.variant.costs in ("switch", "pixel")
        if frames is not None and ctx.goal is not None and pixel:
            c_pixel = pixel_cost(frames, torch.from_numpy(resize_rgb(ctx.goal, s.image_size)))
        timings["pixel_cost_ms"] = (time.perf_counter() - t0) * 1000.0
        c_vlm, tracked, overlays, remembered, sub_goal_z = None, None, [], False, None
        loc: LocalizeResult | None = answers["localize"].result if "localize" in answers else None
        if loc is not None:
            # the first step (O_0); only a look-ahead has candidates to cost at what it finds
            if s.survey and self.variant.look_ahead and "survey" not in ctx.state:
                ctx.state["survey"] = await self._survey(ctx, loc, timings)
            remember_progress(loc, ctx.state)
            loc, remembered = remember_sub_goal(loc, ctx.state)
            if not remembered:
                loc, sub_goal_z = surveyed_sub_goal(loc, ctx.state)
            overlays = [b for b in [loc.end_effector, loc.sub_goal, *loc.interference] if b]
            if frames is not None and loc.end_effector is not None and loc.sub_goal is not None:
                c_vlm, tracked = self._vlm_cost(loc, ctx, o_t, frames, seq, timings, sub_goal_z)
        t0 = time.perf_counter()
        if self.variant.costs == "pixel" and c_pixel is None:
            raise ValueError(f"{self.name} needs a goal image (pixel cost only)")
        w_d = float(answers["switch"].result.w_D) if "switch" in answers else 0.5
        if c_pixel is None and c_vlm is None:
            # nothing to rank by (no look-ahead, no goal image, φC lost the gripper or the
            # sub-goal): follow μ_t, which candidate 0 is, rather than failing the episode's step
            total = torch.zeros(seq.shape[0])
        else:
            total, w_d = switch_costs(c_pixel, c_vlm, w_d)  # Eq. 15
        pick = select(s.selection, seq, total)
        best = pick.best  # n*
        ctx.state["mu_sub"] = _r(cs.mu_sub_from_best(pick.sequence), 6)  # warm start of t+1
        timings["selection_ms"] = (time.perf_counter() - t0) * 1000.0
        timings["total_ms"] = (time.perf_counter() - t_start) * 1000.0
        trace: dict[str, Any] = {
            "method": self.name,
            "mu_vlm": _r(mu_v),
            "mu_sub": _r(mu_sub) if mu_sub is not None else None,
            "mu": _r(mu[0] if mu.ndim == 2 else mu),  # the step μ_t takes now
            "chosen_index": best,
            "selection": s.selection,
            "executed_index": pick.index,  # None: a blend of candidates (docs/planner.md)
            "sequence": _r(pick.sequence, 6),
            "w_D": w_d,
            "no_cost": c_pixel is None and c_vlm is None,
            "sub_goal_remembered": remembered,
            "sub_goal_surveyed": sub_goal_z is not None,
            "costs": {
                "pixel": _r(c_pixel, 4) if c_pixel is not None else None,
                "vlm": _r(c_vlm, 3) if c_vlm is not None else None,
                "total": _r(total, 4),
            },
            "vlm": {k: v.model_dump(mode="json", exclude={"raw"}) for k, v in answers.items()},
            "timings_ms": {k: round(v, 2) for k, v in timings.items()},
            "decision": decision_record(
                best if pick.index is None else pick.index,
                seq.shape[0],
                0 if cfg.include_mean else None,
                {"pixel": c_pixel, "vlm": c_vlm, "total": total if seq.shape[0] > 1 else None},
                w_D=round(float(w_d), 3),
                blended=pick.index is None,  # executed a blend of candidates, not "chosen"
                subtask=loc.subtask_index if loc is not None else None,
            ),
        }
        if tracked is not None:
            trace["tracked_best"] = _r(centres(tracked[:, best]), 2)  # [K, T, 2] at image_size
        return StepDecision(actions=[_r(pick.sequence[0], 6)], trace=trace, overlays=overlays)


for _name, _variant in VARIANTS.items():
    register_planner(_name)(functools.partial(VLMPC, variant=_variant, name=_name))
