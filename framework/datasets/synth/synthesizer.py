"""The synthesizer: renders a scenario's frames (objects, background, materials, shading, sensor noise, GT)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from posekit.datasets.models import load_mesh
from posekit.datasets.objects import get_object, object_names
from posekit.datasets.sensors import CameraPreset, get_preset
from posekit.datasets.synth.background import _Background
from posekit.datasets.synth.camera import _ray_tables, _reads_albedo, scale_sensor, scaled_intrinsics
from posekit.datasets.synth.materials import fill_materials
from posekit.datasets.synth.scenarios import get_scenario
from posekit.datasets.synth.scene import FrameSetup, Placement, Scenario, SceneContext
from posekit.datasets.synth.shading import cast_shadow, shade
from posekit.datasets.synth.state import _SKY, _Maps, _SceneState
from posekit.datasets.textures import sensor_rgb
from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.render import ModelRenderer, default_renderer
from posekit.types import CameraIntrinsics, Frame, FrameId, GroundTruthInstance, ObjectModel

# random streams (spawn keys)
_S_LAYOUT, _S_FRAME, _S_DEPTH, _S_RGB = 1, 2, 3, 4


def _rng(seed: int, stream: int, scene_id: int, im_id: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, scene_id, im_id)))


@dataclass(frozen=True, eq=False)
class SynthFrame:
    """One rendered frame and the maps behind it.

    Attributes:
        frame: the noisy RGB-D frame with ground truth (annotated instances, in order) and
            ``base_from_cam``.
        depth_clean: (H, W) float32 noise-free z-depth, metres, 0 = nothing hit.
        albedo: (H, W, 3) float32 reflectance that went into shading and the sensor model.
        specular: (H, W) float32 specular highlight 0..1 given to the sensor model.
        instance: (H, W) int32 index of the visible annotated instance (-1 elsewhere).
        normals: (H, W, 3) float32 camera-frame geometric normals of the clean render (a view of
            the generator's channels-first buffer).
        labels: scenario-specific facts (pose names, background kind, ...).
    """

    frame: Frame
    depth_clean: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    instance: np.ndarray
    normals: np.ndarray
    labels: dict[str, Any]


class Synthesizer:
    """Renders a scenario's frames; :func:`generate` writes them, :func:`render_frame` renders one.

    Args:
        scenario: a name of :data:`SCENARIOS` or a :class:`Scenario`.
        seed: integer ≥ 0.
        objects: number of annotated instances per scene, or a list of library names (one
            instance each); None = the scenario's default.
        occlusion: clutter and occluders, 0 (none) to 1 (heavy); None = the scenario's default.
        noise: 0 = noise-free depth and colour, 1 = the preset's sensor, > 1 scaled.
        meshes: user mesh files (loaded by :func:`posekit.datasets.models.load_mesh`, units
            guessed); each gets the next obj_id and one instance in every scene.
        width, height: image size; the preset's by default (the focal length scales with it).
        shadows: cast shadows of the key light.

    Attributes:
        models: obj_id → model (library objects first, then the user meshes).
        intrinsics: the camera.
        preset: the camera preset.
        sensor: the (noise-scaled) sensor model, None when ``noise`` is 0.
    """

    def __init__(
        self,
        scenario: str | Scenario,
        *,
        seed: int = 0,
        objects: int | Sequence[str] | None = None,
        occlusion: float | None = None,
        noise: float = 1.0,
        meshes: Sequence[str | os.PathLike[str]] = (),
        width: int | None = None,
        height: int | None = None,
        shadows: bool = True,
    ) -> None:
        self.scenario = get_scenario(scenario)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InputError(f"seed: expected an integer ≥ 0, got {seed!r}")
        self.seed = int(seed)
        occ = self.scenario.occlusion if occlusion is None else occlusion
        if isinstance(occ, bool) or not isinstance(occ, (int, float, np.integer, np.floating)) or not 0.0 <= occ <= 1.0:
            raise InputError(f"occlusion: expected a number in [0, 1], got {occlusion!r}")
        self.occlusion = float(occ)
        self.preset: CameraPreset = get_preset(self.scenario.preset)
        self.sensor = scale_sensor(self.preset.sensor, noise)  # validates noise
        self.noise = float(noise)
        self.intrinsics = scaled_intrinsics(self.preset.intrinsics, width, height)
        self.shadows = bool(shadows)
        self._count, self._pool = self._parse_objects(objects)
        self.models: dict[int, ObjectModel] = {}
        self._by_name: dict[str, ObjectModel] = {}
        for i, name in enumerate(dict.fromkeys(self._pool), start=1):
            self.models[i] = self._by_name[name] = get_object(name, i)
        self._user: list[ObjectModel] = []
        for path in [meshes] if isinstance(meshes, (str, os.PathLike)) else list(meshes):
            obj_id = len(self.models) + 1
            model = load_mesh(path, obj_id=obj_id)
            if "material" not in model.annotations:
                material = {"specular": 0.3, "shininess": 30.0, "metallic": False}
                model = replace(model, annotations={**model.annotations, "material": material})
            self.models[obj_id] = model
            self._user.append(model)
        self._scenes: dict[int, _SceneState] = {}
        self.renderer: ModelRenderer = default_renderer()

    def _parse_objects(self, objects: int | Sequence[str] | None) -> tuple[int | None, list[str]]:
        if objects is None:
            return self.scenario.count, list(self.scenario.objects)
        if isinstance(objects, (int, np.integer)) and not isinstance(objects, bool):
            if objects < 1:
                raise InputError(f"objects: expected a count ≥ 1 or a list of names, got {objects!r}")
            return int(objects), list(self.scenario.objects)
        if isinstance(objects, Sequence) and not isinstance(objects, str) and all(isinstance(o, str) for o in objects):
            if not objects:
                raise InputError("objects: the list of names is empty")
            known = set(object_names())
            for name in objects:
                if name not in known:
                    raise InputError(f"objects: {name!r} is not in the library; known: {', '.join(object_names())}")
            return None, list(objects)
        raise InputError(f"objects: expected a count or a list of library names, got {objects!r}")

    # -- scenes ------------------------------------------------------------------------------

    def _instances(self, rng: np.random.Generator) -> list[ObjectModel]:
        if self._count is None:
            chosen = [self._by_name[n] for n in self._pool]
        else:
            order: list[str] = []
            while len(order) < self._count:  # every pool entry once (shuffled) before repeats
                order += [self._pool[i] for i in rng.permutation(len(self._pool))]
            chosen = [self._by_name[n] for n in order[: self._count]]
        return chosen + self._user

    def scene(self, scene_id: int) -> _SceneState:
        """The (cached) layout of scene ``scene_id``."""
        if scene_id not in self._scenes:
            rng = _rng(self.seed, _S_LAYOUT, scene_id)
            sensor = self.preset.sensor
            ctx = SceneContext(
                self._instances(rng), self.occlusion, self.intrinsics, sensor.min_range_m, sensor.max_range_m
            )
            layout = self.scenario.build(ctx, rng)
            if len(self._scenes) > 4:
                self._scenes.pop(next(iter(self._scenes)))
            self._scenes[scene_id] = _SceneState(layout, ctx, _Background(layout.surfaces))
        return self._scenes[scene_id]

    # -- frames ------------------------------------------------------------------------------

    def render(self, scene_id: int = 0, im_id: int = 0) -> SynthFrame:
        """Render frame ``im_id`` of scene ``scene_id`` (deterministic in seed, scene_id and im_id)."""
        for label, value in (("scene_id", scene_id), ("im_id", im_id)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise InputError(f"{label}: expected an integer ≥ 0, got {value!r}")
        state = self.scene(int(scene_id))
        frame_rng = _rng(self.seed, _S_FRAME, int(scene_id), int(im_id))
        setup = self.scenario.frame(state.context, state.layout, int(im_id), frame_rng)
        return self._render_setup(state, setup, int(scene_id), int(im_id))

    def _render_setup(self, state: _SceneState, setup: FrameSetup, scene_id: int, im_id: int) -> SynthFrame:
        intr = self.intrinsics
        h, w = intr.height, intr.width
        world_from_cam = setup.world_from_cam
        cam_from_world = se3.invert(world_from_cam)
        places = setup.placements
        n_gt = sum(p.annotated for p in places)
        poses = [cam_from_world @ p.world_from_obj for p in places]
        instances = [(p.model, pose) for p, pose in zip(places, poses, strict=True)]
        objs = self.renderer.render_scene(intr, instances, full_masks=True, uvs=True)
        maps = self._geometry(state, objs, world_from_cam)
        self._materials(state, maps, objs, places, poses, world_from_cam)
        shaded, highlight = self._shade(state, maps, places, world_from_cam)
        depth2d = maps.depth.reshape(h, w)
        normals2d = maps.normals.T.reshape(h, w, 3)  # views of the buffers, no copies
        albedo2d = maps.albedo.reshape(h, w, 3)
        highlight2d = highlight.reshape(h, w)
        shaded2d = shaded.reshape(h, w, 3)
        depth_out, rgb8 = self._sense(depth2d, normals2d, albedo2d, highlight2d, shaded2d, scene_id, im_id)
        gt_instance = np.where(maps.instance < n_gt, maps.instance, -1).astype(np.int32).reshape(h, w)
        assert objs.full_masks is not None
        gt = _ground_truth(maps, objs.full_masks, places, poses, n_gt, intr)
        base_from_cam = None
        if state.layout.world_from_base is not None:
            base_from_cam = se3.invert(state.layout.world_from_base) @ world_from_cam
        frame = Frame(
            rgb=rgb8,
            depth=depth_out,
            intrinsics=intr,
            base_from_cam=base_from_cam,
            frame_id=FrameId(scene_id, im_id),
            gt=tuple(gt),
        )
        labels = dict(setup.labels)
        labels["instances"] = [p.label for p in places[:n_gt]]
        labels.update({k: v for k, v in state.layout.extra.items() if isinstance(v, (str, int, float))})
        return SynthFrame(frame, depth2d, albedo2d, highlight2d, gt_instance, normals2d, labels)

    def _sense(
        self,
        depth2d: np.ndarray,
        normals2d: np.ndarray,
        albedo2d: np.ndarray,
        highlight2d: np.ndarray,
        shaded2d: np.ndarray,
        scene_id: int,
        im_id: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The sensor's depth (H, W) float32 and the colour camera's image (H, W, 3) uint8."""
        rng_rgb = _rng(self.seed, _S_RGB, scene_id, im_id)
        if self.sensor is None:
            depth_out = depth2d.copy()
            rgb8 = sensor_rgb(shaded2d, rng_rgb, noise=0.0)
        else:
            depth_out = self.sensor.apply(
                depth2d,
                normals2d,
                _rng(self.seed, _S_DEPTH, scene_id, im_id),
                albedo=albedo2d if _reads_albedo(self.sensor) else None,
                specular=highlight2d,
                intrinsics=self.intrinsics,
            )
            blur = float(rng_rgb.uniform(0.3, 0.9)) if rng_rgb.random() < 0.3 else 0.0
            rgb8 = sensor_rgb(shaded2d, rng_rgb, noise=self.noise, blur_sigma_px=blur)
        return depth_out, rgb8

    def _geometry(self, state: _SceneState, objs: Any, world_from_cam: np.ndarray) -> _Maps:
        """Merge the objects' render with the background cast (flattened buffers)."""
        intr = self.intrinsics
        n = intr.height * intr.width
        bg_t, bg_prim = state.background.cast(world_from_cam, intr)
        obj_d = objs.depth.reshape(-1)
        obj_t = np.where(obj_d > 0, obj_d, np.float32(np.inf))
        use_bg = bg_t < obj_t
        depth = np.where(use_bg, bg_t, obj_t)
        hit = depth < np.inf
        depth[~hit] = 0.0
        instance = np.where(use_bg, np.int32(-1), objs.instance.reshape(-1))
        # geometric normals, channels first: the background's per face (face -1 → 0), the objects' from the render
        obj_n = objs.normals.reshape(-1, 3).T
        if bool(use_bg.any()):
            bg_n = state.background.face_normals_cam(world_from_cam).take(bg_prim, axis=1)
            normals = np.where(use_bg, bg_n, obj_n)
        else:
            normals = np.ascontiguousarray(obj_n)
        return _Maps(
            depth=depth,
            hit=hit,
            instance=instance,
            normals=normals,
            albedo=np.broadcast_to(_SKY, (n, 3)),
            shade_n=normals,
            ks=np.zeros(n, dtype=np.float32),
            shin=np.ones(n, dtype=np.float32),
            metal=np.zeros(n, dtype=bool),
            bg_t=bg_t,
            bg_prim=bg_prim,
        )

    def _materials(
        self,
        state: _SceneState,
        maps: _Maps,
        objs: Any,
        places: list[Placement],
        poses: list[np.ndarray],
        world_from_cam: np.ndarray,
    ) -> None:
        """Fill albedo, shading normals and specular parameters of every hit pixel (:func:`fill_materials`)."""
        fill_materials(state.background, maps, objs, places, poses, world_from_cam, self.intrinsics)

    def _shade(
        self, state: _SceneState, maps: _Maps, places: list[Placement], world_from_cam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Shaded colours (n, 3) float32 and the specular highlight (n,) of every pixel (:func:`shade`)."""

        def shadow(light_world: np.ndarray) -> np.ndarray:
            return cast_shadow(state, maps, places, world_from_cam, light_world, self.intrinsics)

        view = _ray_tables(self.intrinsics).view
        layout = state.layout
        return shade(maps, layout.lights, layout.ambient, view, world_from_cam, shadow if self.shadows else None)


def _ground_truth(
    maps: _Maps,
    full_masks: np.ndarray,
    places: list[Placement],
    poses: list[np.ndarray],
    n_gt: int,
    intr: CameraIntrinsics,
) -> list[GroundTruthInstance]:
    """Ground truth of the first ``n_gt`` placements: pose, visible mask and box, visible fraction."""
    h, w = intr.height, intr.width
    gt = []
    for i in range(n_gt):
        idx = maps.pixels.get(i)
        mask = np.zeros(h * w, dtype=bool)
        box = None
        if idx is not None and len(idx):
            mask[idx] = True
            rows, cols = idx // w, idx % w  # idx is sorted: rows[0] and rows[-1] are the extremes
            box = np.array([cols.min(), rows[0], cols.max() + 1, rows[-1] + 1], dtype=np.float64)
        full = int(np.count_nonzero(full_masks[i]))
        visible = 0 if idx is None else len(idx)
        gt.append(
            GroundTruthInstance(
                obj_id=places[i].model.obj_id,
                cam_from_obj=poses[i],
                bbox_visib_xyxy=box,
                mask_visib=mask.reshape(h, w),
                visib_fract=min(visible / full, 1.0) if full else 0.0,
            )
        )
    return gt


def render_frame(
    scenario: str | Scenario,
    *,
    scene_id: int = 0,
    im_id: int = 0,
    seed: int = 0,
    objects: int | Sequence[str] | None = None,
    occlusion: float | None = None,
    noise: float = 1.0,
    meshes: Sequence[str | os.PathLike[str]] = (),
    width: int | None = None,
    height: int | None = None,
) -> SynthFrame:
    """Render one frame of a scenario: the same frame that :func:`generate` writes for these
    arguments. See :class:`Synthesizer` for the arguments.

    Returns:
        :class:`SynthFrame` — ``.frame`` (noisy RGB-D and GT) and ``.depth_clean`` (noise-free).
    """
    synth = Synthesizer(
        scenario,
        seed=seed,
        objects=objects,
        occlusion=occlusion,
        noise=noise,
        meshes=meshes,
        width=width,
        height=height,
    )
    return synth.render(scene_id, im_id)
