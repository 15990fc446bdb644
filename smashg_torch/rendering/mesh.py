"""Offscreen mesh rendering: pyrender (EGL or OSMesa) or, with no OpenGL at all, matplotlib.

``MeshRenderer(size, backend="auto")`` picks the first backend that works, in the order
``egl``, ``osmesa``, ``matplotlib`` (a ``PYOPENGL_PLATFORM`` already set to ``egl`` or
``osmesa`` is tried first), and says which in :attr:`MeshRenderer.backend` and
:attr:`MeshRenderer.notes`. Set the camera once per sequence (:meth:`MeshRenderer.set_view`),
then ``render(vertices, faces)`` gives an ``(H, W, 3)`` uint8 RGB frame.

PyOpenGL chooses its platform (EGL, OSMesa) once, when it is first imported; switching from
one GL platform to the other inside a process re-imports PyOpenGL and pyrender.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np

from .camera import Camera, fit_camera
from ..errors import RenderError

BACKENDS = ("auto", "egl", "osmesa", "matplotlib")
GL_BACKENDS = ("egl", "osmesa")
#: linear-ish RGB of the skin material and of the background
SKIN = (0.88, 0.66, 0.54)
BACKGROUND = (0.95, 0.95, 0.95)


@dataclass(frozen=True)
class Light:
    """A directional light fixed to the camera: ``color`` (RGB 0..1) at ``intensity``, shining
    along the camera's view direction turned by ``yaw`` (degrees, negative: from the left) and
    ``pitch`` (degrees, positive: from above)."""

    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 0.62
    yaw: float = 0.0
    pitch: float = 0.0


@dataclass(frozen=True)
class Look:
    """What the renderer makes the hand look like: the ``skin`` colour (display RGB 0..1), the
    ``ambient`` light (RGB) and the directional ``lights``. The default is the renderer's own
    look: :data:`SKIN`, a key light from the camera and a fill light from the upper left."""

    skin: tuple[float, float, float] = SKIN
    ambient: tuple[float, float, float] = (0.36, 0.36, 0.36)
    lights: tuple[Light, ...] = (Light((1.0, 1.0, 1.0), 0.62, 0.0, 0.0), Light((1.0, 1.0, 1.0), 0.3, -40.0, 35.0))

_loaded_platform: str | None = None


def _import_pyrender(platform: str):
    """Import pyrender with PyOpenGL on ``platform`` (``egl`` or ``osmesa``)."""
    global _loaded_platform
    if _loaded_platform not in (None, platform) or (
        _loaded_platform is None and "OpenGL" in sys.modules and os.environ.get("PYOPENGL_PLATFORM") != platform
    ):
        for name in [m for m in sys.modules if m == "OpenGL" or m.startswith(("OpenGL.", "pyrender"))]:
            del sys.modules[name]
    os.environ["PYOPENGL_PLATFORM"] = platform
    if not hasattr(np, "infty"):  # pyrender 0.1.45 still uses the alias numpy 2 removed
        np.infty = np.inf
    import pyrender

    _loaded_platform = platform
    return pyrender


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit (V, 3) vertex normals (area-weighted face normals) and unit (F, 3) face normals."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        for c in range(3):
            vn[:, c] += np.bincount(faces[:, k], weights=fn[:, c], minlength=len(vertices))
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    return vn, fn


def outward_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``faces`` wound so that normals point outward (a negative signed volume flips them)."""
    tri = np.asarray(vertices, dtype=float)[faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return faces[:, ::-1].copy() if volume < 0 else faces


# A small Lambert + Blinn-Phong shader used in place of pyrender's PBR one for meshes: the
# PBR shader costs ~6x a flat one on Mesa's llvmpipe (CPU), this one about 1.5x. Colours are
# display (sRGB) values; the uniforms are the ones pyrender sets for its own mesh shader.
_SKIN_VERT = """#version 330 core
layout(location = 0) in vec3 position;
#ifdef NORMAL_LOC
layout(location = NORMAL_LOC) in vec3 normal;
#endif
layout(location = INST_M_LOC) in mat4 inst_m;
uniform mat4 M;
uniform mat4 V;
uniform mat4 P;
out vec3 frag_position;
out vec3 frag_normal;
void main()
{
    mat4 model = M * inst_m;
    vec4 world = model * vec4(position, 1.0);
    frag_position = world.xyz;
#ifdef NORMAL_LOC
    frag_normal = mat3(model) * normal;
#else
    frag_normal = vec3(0.0, 0.0, 1.0);
#endif
    gl_Position = P * V * world;
}
"""
_SKIN_FRAG = """#version 330 core
struct Material { vec4 base_color_factor; };
struct DirectionalLight { vec3 direction; vec3 color; float intensity; };
uniform Material material;
#if MAX_DIRECTIONAL_LIGHTS > 0
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
#endif
uniform int n_directional_lights;
uniform vec3 ambient_light;
uniform vec3 cam_pos;
in vec3 frag_position;
in vec3 frag_normal;
out vec4 frag_color;
void main()
{
    vec3 n = normalize(frag_normal);
    vec3 v = normalize(cam_pos - frag_position);
    float nv = dot(n, v);
    if (nv < 0.0) { n = -n; nv = -nv; }
    vec3 base = material.base_color_factor.rgb;
    vec3 color = base * ambient_light;
#if MAX_DIRECTIONAL_LIGHTS > 0
    for (int i = 0; i < n_directional_lights; i++) {
        vec3 l = -normalize(directional_lights[i].direction);
        vec3 radiance = directional_lights[i].color * directional_lights[i].intensity;
        vec3 h = normalize(l + v);
        float spec = pow(max(dot(n, h), 0.0), 32.0);
        color += radiance * (base * max(dot(n, l), 0.0) + vec3(0.06) * spec);
    }
#endif
    color *= 0.85 + 0.15 * nv;  // slightly darker silhouettes, so that fingers stand apart
    frag_color = vec4(clamp(color, 0.0, 1.0), material.base_color_factor.a);
}
"""


def _skin_shader_dir(pyrender) -> str:
    """A temporary shader folder: the skin shader as mesh.vert/mesh.frag, pyrender's others linked."""
    import tempfile

    src = os.path.join(os.path.dirname(pyrender.__file__), "shaders")
    tmp = tempfile.mkdtemp(prefix="smashg-shaders-")
    for name in os.listdir(src):
        if name not in ("mesh.vert", "mesh.frag"):
            os.symlink(os.path.join(src, name), os.path.join(tmp, name))
    for name, text in (("mesh.vert", _SKIN_VERT), ("mesh.frag", _SKIN_FRAG)):
        with open(os.path.join(tmp, name), "w") as f:
            f.write(text)
    return tmp


class _PyrenderBackend:
    _live = 0  # backends alive in this process (EGL displays are shared between them)

    def __init__(self, platform: str, size: tuple[int, int]):
        pyrender = _import_pyrender(platform)
        self.pyrender = pyrender
        self.platform = platform
        self.width, self.height = size
        self.shader_dir = None
        self.renderer = pyrender.OffscreenRenderer(self.width, self.height)
        _PyrenderBackend._live += 1
        try:
            from pyrender.shader_program import ShaderProgramCache

            self.shader_dir = _skin_shader_dir(pyrender)
            import shutil
            import weakref

            self._rm_shaders = weakref.finalize(self, shutil.rmtree, self.shader_dir, True)  # also at exit
            self.renderer._renderer._program_cache = ShaderProgramCache(shader_dir=self.shader_dir)
            self.look = Look()
            self.scene = pyrender.Scene(bg_color=[*map(float, BACKGROUND), 1.0], ambient_light=list(self.look.ambient))
            self.material = self._material(self.look.skin)
            self.camera = None
            self.camera_node = None
            self.light_nodes = []
            self.mesh_node = None
            # a first render proves the context works (and compiles the shaders)
            self.set_camera(Camera(self.width, self.height, self.width, self.width, self.width / 2, self.height / 2))
            self.render(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0]]), np.array([[0, 1, 2]]))
        except Exception:
            self.close()
            raise

    def _material(self, skin):
        return self.pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[*map(float, skin), 1.0], metallicFactor=0.0, roughnessFactor=0.65, doubleSided=True)

    def set_look(self, look: Look) -> None:
        self.look = look
        self.material = self._material(look.skin)
        self.scene.ambient_light = np.asarray(look.ambient, dtype=float)
        if self.camera is not None:
            self.set_camera(self.camera)

    def set_camera(self, camera: Camera) -> None:
        pr = self.pyrender
        self.camera = camera
        for node in [self.camera_node, *self.light_nodes]:
            if node is not None:
                self.scene.remove_node(node)
        pose = camera.pose_opengl()
        cam = pr.IntrinsicsCamera(camera.fx, camera.fy, camera.cx, camera.cy, znear=camera.znear, zfar=camera.zfar)
        self.camera_node = self.scene.add(cam, pose=pose)
        # the look's lights, fixed to the camera (by default a key light from the camera and a
        # fill light from the upper left)
        self.light_nodes = []
        for light in self.look.lights:
            light_pose = pose.copy()
            if light.yaw or light.pitch:
                tilt = _rotation([1.0, 0.0, 0.0], np.deg2rad(light.pitch)) @ _rotation([0.0, 1.0, 0.0], np.deg2rad(light.yaw))
                light_pose[:3, :3] = pose[:3, :3] @ tilt
            node = pr.DirectionalLight(color=np.asarray(light.color, dtype=float), intensity=float(light.intensity))
            self.light_nodes.append(self.scene.add(node, pose=light_pose))

    def render(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        pr = self.pyrender
        if self.mesh_node is not None:
            self.scene.remove_node(self.mesh_node)
            self.mesh_node = None
        if vertices is not None:
            normals, _ = vertex_normals(vertices, faces)
            prim = pr.Primitive(positions=vertices.astype(np.float32), normals=normals.astype(np.float32),
                                indices=faces.astype(np.uint32), material=self.material)
            self.mesh_node = self.scene.add(pr.Mesh([prim]))
        color, _ = self.renderer.render(self.scene)
        return np.array(color[..., :3])  # a writable copy

    def close(self) -> None:
        renderer, self.renderer = getattr(self, "renderer", None), None
        if renderer is not None:
            _PyrenderBackend._live -= 1
            try:
                if self.platform == "egl" and _PyrenderBackend._live > 0:
                    # pyrender's delete() terminates the EGL display, which every other live
                    # renderer of this process shares: free this one's context only
                    from OpenGL.EGL import eglDestroyContext

                    plat = renderer._platform
                    plat.make_current()
                    renderer._renderer.delete()
                    eglDestroyContext(plat._egl_display, plat._egl_context)
                    plat._egl_context = plat._egl_display = None
                    renderer._renderer = renderer._platform = None
                else:
                    renderer.delete()
            except Exception:
                pass
        if getattr(self, "_rm_shaders", None) is not None:
            self._rm_shaders()

    def __del__(self):
        self.close()


class _MatplotlibBackend:
    """Depth-sorted, flat-shaded triangles drawn with matplotlib's Agg (no z-buffer)."""

    def __init__(self, size: tuple[int, int]):
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import PolyCollection
        from matplotlib.figure import Figure

        self.width, self.height = size
        dpi = 100
        self.fig = Figure(figsize=(self.width / dpi, self.height / dpi), dpi=dpi, facecolor=BACKGROUND)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0, 0, 1, 1))
        ax.set_xlim(0, self.width)
        ax.set_ylim(self.height, 0)
        ax.set_axis_off()
        ax.set_facecolor(BACKGROUND)
        self.collection = PolyCollection([], closed=True, antialiased=True, linewidths=0.6)
        ax.add_collection(self.collection)
        self.camera: Camera | None = None
        self.look = Look()

    def set_look(self, look: Look) -> None:
        self.look = look  # only the skin colour: this backend has its own fixed shading

    def set_camera(self, camera: Camera) -> None:
        self.camera = camera

    def render(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        if vertices is None:
            self.collection.set_verts([])
        else:
            cam = self.camera
            uv, depth = cam.project(vertices)
            _, fn = vertex_normals(cam.to_camera(vertices), faces)
            centres = cam.to_camera(vertices)[faces].mean(axis=1)
            view = -centres / np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-12)
            facing = np.einsum("ij,ij->i", fn, view)
            keep = (facing > 0) & (depth[faces] > cam.znear).all(axis=1)
            order = np.flatnonzero(keep)[np.argsort(-centres[keep, 2])]  # far to near
            light = np.array([0.35, -0.45, -1.0])
            light /= np.linalg.norm(light)
            shade = 0.32 + 0.5 * np.clip(facing[order], 0, 1) + 0.25 * np.clip(fn[order] @ light, 0, 1)
            colors = np.clip(np.asarray(self.look.skin)[None] * shade[:, None] * 1.05, 0, 1)
            rgba = np.concatenate([colors, np.ones((len(order), 1))], axis=1)
            self.collection.set_verts(uv[faces[order]])
            self.collection.set_facecolor(rgba)
            self.collection.set_edgecolor(rgba)
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        return np.array(buf[..., :3])

    def close(self) -> None:
        self.fig = None


def _rotation(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def check_size(size) -> tuple[int, int]:
    try:
        width, height = (int(s) for s in size)
    except (TypeError, ValueError):
        raise RenderError(f"size must be (width, height), got {size!r}") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise RenderError(f"size {width}x{height} out of range (16..4096 each)")
    return width, height


class MeshRenderer:
    """Renders one triangle mesh per frame with a camera fixed over the sequence.

    ``backend``: ``auto`` (first of egl, osmesa, matplotlib that works), ``egl``, ``osmesa``
    (pyrender offscreen; :class:`RenderError` if that GL platform cannot be created) or
    ``matplotlib`` (no OpenGL needed, no z-buffer: faces are depth-sorted).
    """

    def __init__(self, size: tuple[int, int] = (640, 480), backend: str = "auto"):
        if backend not in BACKENDS:
            raise RenderError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.size = check_size(size)
        self.notes: list[str] = []
        self.camera: Camera | None = None
        self._faces_src = self._faces_oriented = None
        if backend == "auto":
            env = os.environ.get("PYOPENGL_PLATFORM")
            order = ([env] if env in GL_BACKENDS else []) + [b for b in GL_BACKENDS if b != env] + ["matplotlib"]
        else:
            order = [backend]
        self._impl = None
        for name in order:
            try:
                self._impl = _MatplotlibBackend(self.size) if name == "matplotlib" else _PyrenderBackend(name, self.size)
            except Exception as exc:  # a missing library or a context that cannot be made
                reason = f"{type(exc).__name__}: {exc}".strip().splitlines()[0][:200]
                self.notes.append(f"{name} unavailable ({reason})")
                if backend != "auto":
                    raise RenderError(f"backend {name!r} is not available here: {reason}") from None
                continue
            self.backend = name
            break
        self.notes.append(f"rendering with {self.backend}")

    def set_view(self, points: np.ndarray, fill: float = 0.8) -> Camera:
        """Fix the camera so that every finite point of ``points`` ``(..., 3)`` (e.g. all the
        sequence's vertices, and its keypoints) is in view; returns the camera."""
        return self.set_camera(fit_camera(points, self.size, fill=fill))

    def set_look(self, look: Look | None = None) -> Look:
        """Set the skin colour and the lights (:class:`Look`; None: the default look) for the
        frames rendered from now on; the camera stays. The matplotlib backend takes only the
        skin colour."""
        look = look or Look()
        self._impl.set_look(look)
        return look

    def set_camera(self, camera: Camera) -> Camera:
        if (camera.width, camera.height) != self.size:
            raise RenderError(f"camera is {camera.width}x{camera.height} but the renderer is {self.size[0]}x{self.size[1]}")
        self.camera = camera
        self._impl.set_camera(camera)
        return camera

    def render(self, vertices: np.ndarray | None, faces: np.ndarray | None = None) -> np.ndarray:
        """``vertices`` (V, 3) and ``faces`` (F, 3) -> (H, W, 3) uint8 RGB. ``None`` vertices
        give the empty background. Without a camera set, one is fitted to this mesh."""
        if vertices is not None:
            vertices = np.asarray(vertices, dtype=np.float64)
            if vertices.ndim != 2 or vertices.shape[1] != 3:
                raise RenderError(f"vertices must have shape (V, 3), got {vertices.shape}")
            if not np.isfinite(vertices).all():
                raise RenderError("vertices contain NaN or infinite values")
            faces = np.asarray(faces)
            if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
                raise RenderError(f"faces must be integers of shape (F, 3), got {faces.dtype} {faces.shape}")
            if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
                raise RenderError(f"faces index vertices outside 0..{len(vertices) - 1}")
            if faces is not self._faces_src:  # orient once per face array
                self._faces_src, self._faces_oriented = faces, outward_faces(vertices, faces.astype(np.int64))
            faces = self._faces_oriented
            if self.camera is None:
                self.set_view(vertices)
        elif self.camera is None:
            raise RenderError("set a camera (set_view) before rendering an empty frame")
        return self._impl.render(vertices, faces)

    def close(self) -> None:
        if self._impl is not None:
            self._impl.close()
            self._impl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
