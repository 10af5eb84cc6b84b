"""A rendered camera: the robot's and the attachments' URDF meshes (with their tags), a concrete
floor and the light, drawn by OpenGL from the camera's pose, headless (issue 19).

The renderer is moderngl on an EGL context of its own (``backend="egl"``:
no display, no X server), which on a machine without a GPU is Mesa's
llvmpipe, software OpenGL 4.5. Everything is uploaded once (each URDF
visual's triangles, flat-shaded, the tags' prints, the floor's texture);
a frame sets the poses, draws with 4x MSAA, resolves and reads the BGR
image back in one copy. The projection is the intrinsics' pinhole exactly
(fx, fy, cx, cy, OpenCV's pixel centres: u = fx X / Z + cx names the
centre of pixel column u); a lens's distortion is applied afterwards with
cv2.remap, through the synthetic camera's own lens maps (synthetic._pinhole
draws the larger pinhole picture the lens reaches into, _through_lens bends
it). ``tests/test_rendered_camera.py`` checks the projection at known
pixels and by the console's own detector, which finds the tags' corners
where the pinhole model puts them.

Chosen by measurement on this 2-core machine (no GPU; Mesa 22.3 llvmpipe),
each library drawing the simulated change's scene (robot, hammer, floor: 21 +
5 URDF visuals, about 3,500 triangles) with flat colours and one directional
light, 4x MSAA, the median of 30 frames including the read-back into numpy:

| library (version), context               | 1280x720 | 960x540 |
|------------------------------------------|----------|---------|
| moderngl 5.13 + glcontext 3.2, EGL       | 25 ms    | 16 ms   |
| VTK 9.7.2 wheel, EGL (vtkEGLRenderWindow)| 78-86 ms | 48 ms   |
| VTK 9.7.2 wheel, OSMesa (libosmesa6)     | 102 ms   | 87 ms   |
|   VTK, EGL, no anti-aliasing             | 24 ms    | 14 ms   |
|   VTK, EGL, FXAA instead of MSAA         | 47 ms    |         |
| pyrender 0.1.45, EGL, lit (its PBR)      | 197 ms   | 120 ms  |
|   pyrender, EGL, unlit (RenderFlags.FLAT)| 43 ms    | 25 ms   |
| pyrender 0.1.45, OSMesa                  | fails: the PyOpenGL 3.1.0 it pins has |
|                                          | no OSMesaCreateContextAttribs         |

All three run headless here. VTK's wheel tries X first (a warning, then
EGL) unless VTK_DEFAULT_OPENGL_WINDOW names the EGL or OSMesa window; its
MSAA costs it 55-60 ms more than the same 4 samples through moderngl, and
vtkWindowToImageFilter's read-back alone was 24-90 ms (GetPixelData: 1-7
ms). FXAA only smooths the edges it sees, it does not give an edge's
coverage. pyrender's physically based shader is most of its time under
llvmpipe. moderngl is the fastest with real coverage anti-aliasing, is two
small wheels (moderngl, glcontext) over Debian's Mesa EGL (libegl1,
libegl-mesa0, libgl1-mesa-dri), needs no environment variable, and takes the
projection as the intrinsics' matrix. This module's whole frame (the prints'
and the floor's textures too) is 29 ms at 1280x720 and 18 ms at 960x540
(scripts/render_benchmark.py). Supersampling 2 x 2 on top of the MSAA
(``supersampling=2``) was 84-93 ms at 1280x720, and is not needed (below).
Anisotropic filtering of the floor's texture cost 95 ms a frame under
llvmpipe: the floor is filtered trilinearly, the tags' prints anisotropically
(they are small).

The tags: the description's meshes draw each plate as a white plate and one
black square (console.description.meshes.tag_plate), which no detector can
decode, so the renderer draws each tag's print, from the tags of the robot's
and the attachments' configs, as a texture over the white plate's face (the
36h11 code, its black border and the quiet zone; 80 texels a cell,
mipmapped), in place of the black square's mesh. The print's edges are then
the texture's, filtered, rather than polygon edges: with the border drawn as
a polygon (4x MSAA: each edge's coverage in quarters) the detector's corners
were up to 0.12 px off the pinhole's (2.8-3.8 mm at 2.7 m); from the texture
within 0.03 px, as 2 x 2 supersampling gave.

A SceneRenderer holds an OpenGL context: make it in the process that
renders (a context does not survive a fork), and use it from one thread at
a time (``render`` makes the context current on the calling thread and
releases it, under a lock). llvmpipe draws on as many threads as the
machine has cores (LP_NUM_THREADS sets fewer).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import moderngl
import numpy as np
import trimesh
import yourdfpy

from console.camera.intrinsics import CameraIntrinsics
from console.camera.synthetic import _pinhole, _through_lens
from console.camera.tag_drawing import QUIET_ZONE
from console.core.compensation import frame_in_link
from console.core.model import JOINT_NAMES, Attachment, RobotModel, TagPlate
from console.description.build import PACKAGE, package_path
from console.description.urdf import CAMERA_LINK, CAMERA_OPTICAL_LINK

TAG_BLACK = "tag_black"  # the description's material of a tag's black square
# The camera's own housing is not drawn: the view starts inside it.
HIDDEN_LINKS = (CAMERA_LINK, CAMERA_OPTICAL_LINK)
MSAA_SAMPLES = 4  # llvmpipe's most
NEAR_M, FAR_M = 0.03, 400.0
FLOOR_HALF_M = 150.0  # the floor's square, about the world's origin
FLOOR_TILE_M = 2.0  # one repeat of its texture
FLOOR_ALBEDO = 0.52  # concrete's grey
BACKGROUND_BGR = (0.66, 0.64, 0.62)  # a hall's far wall, beyond the floor's horizon
# 80 texels a cell, the quiet zone 128: every edge of the print stays on a texel's edge down to
# the mipmap level of 5 texels a cell (a tag at 6-12 px a cell is drawn from levels 2-4)
_CELL_TEXELS = 80


@dataclass(frozen=True)
class Light:
    """Ambient light and one directional light (the sun, or a hall's lamps), as fractions of a
    white surface's full brightness; ``dim`` scales both."""

    ambient: float = 0.45
    directional: float = 0.55
    # the direction the light travels, in the world: from behind the robot, high
    direction: tuple[float, float, float] = (0.45, -0.25, -0.86)
    dim: float = 1.0

    def dimmed(self, factor: float) -> Light:
        return Light(self.ambient, self.directional, self.direction, self.dim * factor)


@dataclass(frozen=True)
class Occluder:
    """A box in the scene that is neither the robot nor an attachment (a loose hose swinging in
    front of the lens, a beam): drawn solid, it hides what is behind it as any mesh does."""

    T_world_box: np.ndarray  # the box's centre and axes
    size_m: tuple[float, float, float]  # its edges along those axes
    colour: tuple[float, float, float] = (0.12, 0.12, 0.13)  # RGB: a black rubber hose


@dataclass(frozen=True)
class ScenePose:
    """Where everything is for one frame."""

    joints_rad: np.ndarray  # theta1..theta5
    T_world_base: np.ndarray
    T_world_tees: dict[str, np.ndarray]  # each attachment drawn: its {T}, the URDF's root
    T_world_camera: np.ndarray  # {C}, OpenCV's optical frame


_SOLID_VS = """
#version 330
uniform mat4 mvp;
uniform mat3 rotation;  // model to world
in vec3 in_position;
in vec3 in_normal;
out vec3 normal;
out vec3 position;
uniform mat4 model;
void main() {
    gl_Position = mvp * vec4(in_position, 1.0);
    normal = rotation * in_normal;
    position = (model * vec4(in_position, 1.0)).xyz;
}
"""
_SOLID_FS = """
#version 330
uniform vec3 colour;  // RGB
uniform vec3 eye;
uniform vec3 light_direction;
uniform float ambient;
uniform float directional;
in vec3 normal;
in vec3 position;
out vec3 bgr;
void main() {
    vec3 n = normalize(normal);
    if (dot(n, eye - position) < 0.0) n = -n;  // both faces lit as the one seen
    float light = ambient + directional * max(dot(n, -light_direction), 0.0);
    bgr = clamp(colour * light, 0.0, 1.0).bgr;
}
"""
_TEXTURED_VS = """
#version 330
uniform mat4 mvp;
uniform mat4 model;
in vec3 in_position;
in vec2 in_uv;
out vec2 uv;
out vec3 position;
void main() {
    gl_Position = mvp * vec4(in_position, 1.0);
    uv = in_uv;
    position = (model * vec4(in_position, 1.0)).xyz;
}
"""
_TEXTURED_FS = """
#version 330
uniform sampler2D print;
uniform vec3 colour;  // the texture's grey times this
uniform vec3 normal;  // in the world
uniform bool one_sided;  // a print: not seen from behind its plate
uniform vec3 eye;
uniform vec3 light_direction;
uniform float ambient;
uniform float directional;
in vec2 uv;
in vec3 position;
out vec3 bgr;
void main() {
    vec3 n = normal;
    if (dot(n, eye - position) < 0.0) {
        if (one_sided) discard;
        n = -n;
    }
    float light = ambient + directional * max(dot(n, -light_direction), 0.0);
    bgr = clamp(texture(print, uv).r * colour * light, 0.0, 1.0).bgr;
}
"""


def projection(camera: CameraIntrinsics, near_m: float = NEAR_M, far_m: float = FAR_M):
    """The clip matrix of the pinhole ``camera`` for points in its OpenCV frame: pixel column u
    (centre at u, as OpenCV's) is window x = u + 0.5 and row v window y = v + 0.5, so the rows
    read back from the bottom up are the image's from the top."""
    w, h = camera.width_px, camera.height_px
    return np.array(
        [
            [2 * camera.fx_px / w, 0.0, (2 * camera.cx_px + 1) / w - 1, 0.0],
            [0.0, 2 * camera.fy_px / h, (2 * camera.cy_px + 1) / h - 1, 0.0],
            [0.0, 0.0, (far_m + near_m) / (far_m - near_m), -2 * far_m * near_m / (far_m - near_m)],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )


def plate_texture(tag_id: int, cell_texels: int = _CELL_TEXELS) -> np.ndarray:
    """The printed plate: the tag (8 x 8 cells: the black border cell and the 6 x 6 code) on its
    white quiet zone, grey levels, row 0 at the top of the print. ``cell_texels`` times the
    quiet zone's fraction must be whole (every edge on a texel's edge)."""
    margin = QUIET_ZONE * 8 * cell_texels
    if abs(margin - round(margin)) > 1e-9:
        raise ValueError(f"{cell_texels} texels a cell put the quiet zone's edge inside a texel")
    marker = cv2.aruco.generateImageMarker(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
        tag_id,
        8 * cell_texels,
        borderBits=1,
    )
    m = int(round(margin))
    return cv2.copyMakeBorder(marker, m, m, m, m, cv2.BORDER_CONSTANT, value=255)


def concrete_texture(size_px: int = 512, seed: int = 7) -> np.ndarray:
    """A grey that repeats seamlessly: blotches and grain about 1 (float32, mean 1, a few per
    cent each way), the same for a seed."""
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(size_px)
    k = np.hypot(f[:, None], f[None, :])
    k[0, 0] = 1.0
    blotches = np.real(np.fft.ifft2(np.fft.fft2(rng.normal(size=(size_px,) * 2)) / k**1.3))
    blotches[...] = (blotches - blotches.mean()) / blotches.std()
    grain = rng.normal(size=(size_px,) * 2)
    return (1.0 + 0.035 * blotches + 0.02 * grain).astype(np.float32)


def _flat(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each triangle's own corners with its face's normal, interleaved (3 per face, 6 floats)."""
    corners = vertices[faces]  # (n, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(lengths > 0, lengths, 1.0)
    return np.c_[corners.reshape(-1, 3), np.repeat(normals, 3, axis=0)].astype("f4")


def _square(half_x: float, half_y: float, uv: np.ndarray) -> np.ndarray:
    """Two triangles of a z = 0 rectangle, each corner with its uv (4, 2: the corners at -x -y,
    +x -y, +x +y, -x +y)."""
    xy = np.array([[-half_x, -half_y], [half_x, -half_y], [half_x, half_y], [-half_x, half_y]])
    order = [0, 1, 2, 0, 2, 3]
    return np.c_[xy[order], np.zeros(6), uv[order]].astype("f4")


def _load(urdf: Path) -> yourdfpy.URDF:
    root = Path(urdf).resolve().parent.parent  # the package's root (urdf/ and meshes/ in it)

    def filename(fname: str) -> str:
        if fname.startswith(f"package://{PACKAGE}/"):
            return str(package_path(fname, root))
        return yourdfpy.filename_handler_magic(fname, dir=str(Path(urdf).parent))

    return yourdfpy.URDF.load(str(urdf), filename_handler=filename)


@dataclass
class _Visual:
    node: str  # the URDF scene graph's node: its pose in the URDF's root
    vao: moderngl.VertexArray
    colour: tuple[float, float, float]


@dataclass
class _Tag:
    link: str | None  # the robot's link it is on (None: an attachment's {T})
    T_link_tag: np.ndarray
    vao: moderngl.VertexArray
    texture: moderngl.Texture


class SceneRenderer:
    """The robot, the attachments, the floor and the light, rendered as ``camera`` sees them.

    Built once (the meshes, the tags' prints and the floor uploaded); ``render`` only poses
    them. ``attachment_urdfs`` maps an attachment's name to its URDF (root link at {T});
    the tags come from the configs (``robot``, ``attachments``; by default the assets' own).
    ``supersampling`` n draws n x n times the pixels and averages them down, on top of the
    MSAA.
    """

    def __init__(
        self,
        camera: CameraIntrinsics,
        robot_urdf: Path,
        attachment_urdfs: Mapping[str, Path],
        robot: RobotModel | None = None,
        attachments: Mapping[str, Attachment] | None = None,
        supersampling: int = 1,
        samples: int = MSAA_SAMPLES,
    ) -> None:
        if robot is None or attachments is None:
            from console.config import load_attachment, load_robot

            robot = robot or load_robot()
            attachments = attachments or {n: load_attachment(n) for n in attachment_urdfs}
        self.camera = camera
        self._lock = threading.Lock()
        self._pinhole, _ = _pinhole(camera)  # a lens with distortion: the larger picture it bends
        s = int(supersampling)
        if s < 1:
            raise ValueError("supersampling must be 1 or more")
        self._supersampling = s
        p = self._pinhole
        self._projection = projection(
            CameraIntrinsics(
                p.width_px * s,
                p.height_px * s,
                p.fx_px * s,
                p.fy_px * s,
                s * (p.cx_px + 0.5) - 0.5,  # the same rays through the finer pixels' centres
                s * (p.cy_px + 0.5) - 0.5,
                (0.0,) * len(p.distortion_coefficients),
            )
        )
        self._size = (p.width_px * s, p.height_px * s)

        self._robot = _load(robot_urdf)
        self._attachments = {name: _load(path) for name, path in attachment_urdfs.items()}
        try:
            self._ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:  # moderngl raises a bare Exception when EGL is missing
            raise RuntimeError(
                "no headless OpenGL context through EGL: Debian's libegl1, libegl-mesa0 and "
                f"libgl1-mesa-dri give one ({exc})"
            ) from exc
        try:
            self._build(robot, attachments, samples)
        finally:
            self._ctx.__exit__(None, None, None)  # current on no thread until a render

    def _build(
        self, robot: RobotModel, attachments: Mapping[str, Attachment], samples: int
    ) -> None:
        ctx = self._ctx
        self.gl_renderer = ctx.info["GL_RENDERER"]
        self.gl_version = ctx.info["GL_VERSION"]
        self._solid = ctx.program(vertex_shader=_SOLID_VS, fragment_shader=_SOLID_FS)
        self._textured = ctx.program(vertex_shader=_TEXTURED_VS, fragment_shader=_TEXTURED_FS)

        def visuals(urdf: yourdfpy.URDF) -> list[_Visual]:
            materials = {m.name: m for m in urdf.robot.materials}
            out = []
            for link in urdf.robot.links:
                if link.name in HIDDEN_LINKS:
                    continue
                for visual in link.visuals:
                    material = visual.material
                    if material is not None and material.color is None:
                        material = materials.get(material.name, material)
                    if material is not None and material.name == TAG_BLACK:
                        continue  # the tag's print is drawn in its place
                    mesh = urdf.scene.geometry.get(visual.name)
                    if mesh is None or visual.name not in urdf.scene.graph.nodes_geometry:
                        continue
                    rgba = (
                        material.color.rgba
                        if material is not None and material.color is not None
                        else (0.6, 0.6, 0.6, 1.0)
                    )
                    buffer = ctx.buffer(_flat(np.asarray(mesh.vertices), np.asarray(mesh.faces)))
                    vao = ctx.vertex_array(
                        self._solid, [(buffer, "3f 3f", "in_position", "in_normal")]
                    )
                    out.append(_Visual(visual.name, vao, tuple(float(c) for c in rgba[:3])))
            return out

        cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        self._box = ctx.vertex_array(
            self._solid,
            [(ctx.buffer(_flat(cube.vertices, cube.faces)), "3f 3f", "in_position", "in_normal")],
        )
        self._robot_visuals = visuals(self._robot)
        self._attachment_visuals = {n: visuals(u) for n, u in self._attachments.items()}

        def tag(plate: TagPlate, link: str | None) -> _Tag:
            h = plate.size_m * (0.5 + QUIET_ZONE)  # the white plate's face, the print on it
            # uv (0, 0) is the print's top left (texture row 0): the tag's X right, Y up
            uv = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
            buffer = ctx.buffer(_square(h, h, uv))
            vao = ctx.vertex_array(self._textured, [(buffer, "3f 2f", "in_position", "in_uv")])
            print_ = plate_texture(plate.tag_id)
            texture = ctx.texture(print_.shape[::-1], 1, print_.tobytes(), alignment=1)
            texture.repeat_x = texture.repeat_y = False
            texture.build_mipmaps()
            texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            texture.anisotropy = 16.0
            return _Tag(link, frame_in_link(plate.frame), vao, texture)

        self._robot_tags = [tag(p, p.frame.link) for p in robot.reference_tags]
        self._attachment_tags = {
            name: [tag(p, None) for p in attachments[name].tags] for name in self._attachments
        }

        concrete = concrete_texture()
        self._floor_texture = ctx.texture(concrete.shape[::-1], 1, concrete.tobytes(), dtype="f4")
        self._floor_texture.build_mipmaps()
        self._floor_texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self._floor_texture.anisotropy = 1.0  # anisotropic under llvmpipe: +95 ms a frame
        corners_uv = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        floor = _square(FLOOR_HALF_M, FLOOR_HALF_M, corners_uv * FLOOR_HALF_M / FLOOR_TILE_M)
        self._floor = ctx.vertex_array(
            self._textured, [(ctx.buffer(floor), "3f 2f", "in_position", "in_uv")]
        )

        self.samples = min(samples, ctx.max_samples) if samples > 1 else 0
        size = self._size
        self._msaa = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer(size, 3, samples=self.samples)],
            depth_attachment=ctx.depth_renderbuffer(size, samples=self.samples),
        )
        self._resolved = (
            ctx.framebuffer(color_attachments=[ctx.renderbuffer(size, 3)])
            if self.samples
            else self._msaa
        )

    def render(
        self,
        joints_rad: np.ndarray,
        T_world_base: np.ndarray,
        T_world_tees: Mapping[str, np.ndarray],
        T_world_camera: np.ndarray,
        light: Light = Light(),
        occluders: Sequence[Occluder] = (),
    ) -> np.ndarray:
        """The camera's image, BGR uint8 (height x width x 3 of the intrinsics): the robot at
        ``joints_rad`` with its base at ``T_world_base``, each named attachment's {T} at its
        ``T_world_tees`` entry (those not named are not drawn), and the ``occluders``, seen
        from {C} at ``T_world_camera`` (OpenCV's optical frame), through the lens."""
        if self._ctx is None:
            raise RuntimeError("the renderer is closed")
        unknown = set(T_world_tees) - set(self._attachments)
        if unknown:
            raise KeyError(f"no URDF for attachment(s) {sorted(unknown)}")
        with self._lock, self._ctx:
            image = self._draw(
                np.asarray(joints_rad, dtype=float),
                np.asarray(T_world_base, dtype=float),
                {n: np.asarray(T, dtype=float) for n, T in T_world_tees.items()},
                np.asarray(T_world_camera, dtype=float),
                light,
                occluders,
            )
        if self._supersampling > 1:
            image = cv2.resize(
                image,
                (self._pinhole.width_px, self._pinhole.height_px),
                interpolation=cv2.INTER_AREA,
            )
        return _through_lens(image, self.camera)

    def render_pose(self, pose: ScenePose, light: Light = Light()) -> np.ndarray:
        return self.render(
            pose.joints_rad, pose.T_world_base, pose.T_world_tees, pose.T_world_camera, light
        )

    def _draw(
        self, joints, T_world_base, T_world_tees, T_world_camera, light, occluders
    ) -> np.ndarray:
        ctx = self._ctx
        self._robot.update_cfg(dict(zip(JOINT_NAMES, joints)))
        clip_world = self._projection @ np.linalg.inv(T_world_camera)
        direction = np.asarray(light.direction, dtype=float)
        direction /= np.linalg.norm(direction)
        for program in (self._solid, self._textured):
            program["eye"].value = tuple(T_world_camera[:3, 3])
            program["light_direction"].value = tuple(direction)
            program["ambient"].value = light.ambient * light.dim
            program["directional"].value = light.directional * light.dim

        self._msaa.use()
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        ctx.polygon_offset = (0.0, 0.0)
        ctx.clear(*BACKGROUND_BGR[::-1], 1.0, depth=1.0)

        def textured(vao, T_world_model, texture, colour, print_=True) -> None:
            p = self._textured
            p["one_sided"].value = print_
            p["mvp"].write((clip_world @ T_world_model).T.astype("f4").tobytes())
            p["model"].write(T_world_model.T.astype("f4").tobytes())
            p["normal"].value = tuple(T_world_model[:3, 2])
            p["colour"].value = colour
            texture.use(0)
            p["print"].value = 0
            vao.render()

        def solid(visuals: list[_Visual], graph, T_world_root: np.ndarray) -> None:
            p = self._solid
            for v in visuals:
                T = T_world_root @ graph.get(v.node)[0]
                p["mvp"].write((clip_world @ T).T.astype("f4").tobytes())
                p["model"].write(T.T.astype("f4").tobytes())
                p["rotation"].write(T[:3, :3].T.astype("f4").tobytes())
                p["colour"].value = v.colour
                v.vao.render()

        textured(self._floor, np.eye(4), self._floor_texture, (FLOOR_ALBEDO,) * 3, print_=False)
        solid(self._robot_visuals, self._robot.scene.graph, T_world_base)
        for name, T_world_tee in T_world_tees.items():
            solid(self._attachment_visuals[name], self._attachments[name].scene.graph, T_world_tee)
        for box in occluders:
            T = np.asarray(box.T_world_box, dtype=float)
            p = self._solid
            p["mvp"].write((clip_world @ T @ np.diag([*box.size_m, 1.0])).T.astype("f4").tobytes())
            p["model"].write((T @ np.diag([*box.size_m, 1.0])).T.astype("f4").tobytes())
            # a box's faces keep their axes under its scaling: the rotation turns its normals
            p["rotation"].write(T[:3, :3].T.astype("f4").tobytes())
            p["colour"].value = tuple(float(c) for c in box.colour)
            self._box.render()
        # the prints on their plates' faces (z = 0 of the tag's frame, as the plate's white face)
        ctx.polygon_offset = (-1.0, -2.0)
        for t in self._robot_tags:
            T = T_world_base @ self._robot.get_transform(t.link) @ t.T_link_tag
            textured(t.vao, T, t.texture, (1.0, 1.0, 1.0))
        for name, T_world_tee in T_world_tees.items():
            for t in self._attachment_tags[name]:
                textured(t.vao, T_world_tee @ t.T_link_tag, t.texture, (1.0, 1.0, 1.0))
        ctx.polygon_offset = (0.0, 0.0)

        if self._resolved is not self._msaa:
            ctx.copy_framebuffer(self._resolved, self._msaa)
        w, h = self._size
        image = np.empty((h, w, 3), np.uint8)
        self._resolved.read_into(image, components=3, alignment=1)
        return image

    def close(self) -> None:
        """Releases the OpenGL context (and every object in it)."""
        with self._lock:
            if self._ctx is not None:
                self._ctx.release()
                self._ctx = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def change_poses(
    times_s: Sequence[float], seed: int = 1, attachment: str = "breaker_hammer"
) -> list[ScenePose]:
    """The simulated change's scene (console.recording.simulate) at ``times_s``: the robot's
    joints and base, the hammer's {T} as it is lifted, and the turret camera's {C}, all in the
    world."""
    from console.config import load_attachment, load_robot
    from console.core.cylinders import link_frames
    from console.core.docking import docking_geometry
    from console.core.model import LINK_NAMES
    from console.recording.simulate import Timeline, base_pose, change_motion, lifted_tee

    robot, part = load_robot(), load_attachment(attachment)
    serial_hz = 100.0
    motion = change_motion(robot, part, Timeline(), serial_hz, np.random.default_rng(seed))
    geometry = docking_geometry(robot, part, part.rest_rz_rad)
    T_link_camera = frame_in_link(robot.camera_mount)
    camera_link = LINK_NAMES.index(robot.camera_mount.link)
    poses = []
    for at_s in times_s:
        i = min(int(round(at_s * serial_hz)), motion.t.size - 1)
        joints = motion.joints_rad[i]
        T_world_base = base_pose(*motion.base_xyyaw[i])
        T_world_tee = lifted_tee(motion.T_world_tee, geometry, float(motion.lift_rad[i]))
        T_base_camera = link_frames(robot.arm, joints)[camera_link] @ T_link_camera
        poses.append(
            ScenePose(joints, T_world_base, {attachment: T_world_tee}, T_world_base @ T_base_camera)
        )
    return poses
