"""The same scene drawn by a real OpenGL implementation (Mesa's llvmpipe through moderngl's EGL
backend): the oracle the renderer's tests and benchmark compare against.

Optional: needs the ``moderngl`` package and Mesa's EGL/GL libraries (Debian: ``libegl1
libegl-mesa0 libgl1 libgl1-mesa-dri``). :func:`available` says whether it works here, and why
not. The GLSL below is an independent transcription of RTR4 chapter 5 (every light type and
falloff of :mod:`animkit.render.lights`, Gooch and Lambert) in the style of the reference
shaders in ``../shared/data/render/shaders``; nothing here is shared with the NumPy renderer
except the scene description.

GL has no [0, 1] clip range without glClipControl (which moderngl does not expose), so a [0, 1]
projection is drawn as z' = 2z − w: the same clipped volume and the same window depth.
"""

import functools

import numpy as np

from animkit.errors import MissingDependencyError, require

from .lights import CapsuleLight, DirectionalLight, InverseSquare, PointLight, Smooth, SpotLight

MAX_LIGHTS = 128

_COMMON = """
#define MAX_LIGHTS %d
uniform int   u_num_lights;
uniform int   u_kind[MAX_LIGHTS];      // 0 directional, 1 point, 2 spot, 3 capsule
uniform vec3  u_pos[MAX_LIGHTS];       // position (capsule: end a)
uniform vec3  u_dir[MAX_LIGHTS];       // directional: travel direction; spot: axis; capsule: end b
uniform vec3  u_color[MAX_LIGHTS];
uniform int   u_falloff[MAX_LIGHTS];   // 0 inverse square, 1 smooth (eq. 5.16)
uniform vec4  u_fparam[MAX_LIGHTS];    // r0, epsilon (-1: none), r_min (-1: none), r_max (-1: none)
uniform vec3  u_spot[MAX_LIGHTS];      // cos umbra, cos penumbra, profile (0 frostbite, 1 threejs)
uniform vec3  u_eye;
uniform vec3  u_surface;
uniform int   u_shading_model;         // 0 gooch, 1 lambert

float f_dist(int i, float r) {
    vec4 q = u_fparam[i];
    if (u_falloff[i] == 1) {
        float x = 1.0 - (r / q.w) * (r / q.w);
        x = max(x, 0.0);
        return x * x;                                   // eq. 5.16
    }
    float rc = q.z >= 0.0 ? max(r, q.z) : r;             // eq. 5.13
    float f = q.x * q.x / (rc * rc + max(q.y, 0.0));    // eqs. 5.11, 5.12
    if (q.w > 0.0) {
        float x = r / q.w;
        float w = max(1.0 - x * x * x * x, 0.0);
        f *= w * w;                                     // eq. 5.14
    }
    return f;
}

void light_at(int i, vec3 p, out vec3 l, out vec3 c) {
    int k = u_kind[i];
    if (k == 0) { l = -normalize(u_dir[i]); c = u_color[i]; return; }
    vec3 src = u_pos[i];
    if (k == 3) {                                       // closest point on the segment
        vec3 ab = u_dir[i] - u_pos[i];
        float len2 = dot(ab, ab);
        float t = len2 > 0.0 ? clamp(dot(p - u_pos[i], ab) / len2, 0.0, 1.0) : 0.0;
        src = u_pos[i] + t * ab;
    }
    vec3 d = src - p;
    float r = length(d);
    l = d / r;
    c = u_color[i] * f_dist(i, r);
    if (k == 2) {                                       // eq. 5.18
        float cs = dot(normalize(u_dir[i]), -l);
        float t = clamp((cs - u_spot[i].x) / (u_spot[i].y - u_spot[i].x), 0.0, 1.0);
        c *= u_spot[i].z > 0.5 ? t * t * (3.0 - 2.0 * t) : t * t;
    }
}

vec3 shade(vec3 p, vec3 n) {
    vec3 v = normalize(u_eye - p);
    vec3 c_cool = vec3(0.0, 0.0, 0.55) + 0.25 * u_surface;
    vec3 c_warm = vec3(0.3, 0.3, 0.0) + 0.25 * u_surface;
    vec3 c = u_shading_model == 0 ? 0.5 * c_cool : vec3(0.0);
    for (int i = 0; i < u_num_lights; ++i) {
        vec3 l, cl;
        light_at(i, p, l, cl);
        float ndl = clamp(dot(l, n), 0.0, 1.0);
        if (u_shading_model == 0) {
            vec3 rr = reflect(-l, n);
            float s = clamp(100.0 * dot(rr, v) - 97.0, 0.0, 1.0);
            c += ndl * cl * (s * vec3(2.0) + (1.0 - s) * c_warm);
        } else {
            c += ndl * cl * u_surface;
        }
    }
    return c;
}
""" % MAX_LIGHTS

_VERT_PIXEL = """#version 330
uniform mat4 u_mvp; uniform mat4 u_model; uniform mat3 u_normal_matrix; uniform float u_logfc;
in vec3 in_pos; in vec3 in_nrm;
out vec3 v_wpos; out vec3 v_wnrm; out float v_w;
void main() {
    v_wpos = (u_model * vec4(in_pos, 1.0)).xyz;
    v_wnrm = u_normal_matrix * in_nrm;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    v_w = gl_Position.w;
}
"""

_FRAG_PIXEL = """#version 330
%s
uniform float u_logfc;
in vec3 v_wpos; in vec3 v_wnrm; in float v_w;
layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_prim;
void main() {
    f_color = vec4(shade(v_wpos, normalize(v_wnrm)), 1.0);
    f_prim = float(gl_PrimitiveID + 1);
    if (u_logfc > 0.0) gl_FragDepth = log2(max(1e-6, 1.0 + v_w)) * u_logfc * 0.5;  // eq. 4.79
    else gl_FragDepth = gl_FragCoord.z;
}
""" % _COMMON

_VERT_GOURAUD = """#version 330
%s
uniform mat4 u_mvp; uniform mat4 u_model; uniform mat3 u_normal_matrix;
in vec3 in_pos; in vec3 in_nrm;
out vec3 v_color; out float v_w;
void main() {
    v_color = shade((u_model * vec4(in_pos, 1.0)).xyz, normalize(u_normal_matrix * in_nrm));
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    v_w = gl_Position.w;
}
""" % _COMMON

_FRAG_GOURAUD = """#version 330
uniform float u_logfc;
in vec3 v_color; in float v_w;
layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_prim;
void main() {
    f_color = vec4(v_color, 1.0);
    f_prim = float(gl_PrimitiveID + 1);
    if (u_logfc > 0.0) gl_FragDepth = log2(max(1e-6, 1.0 + v_w)) * u_logfc * 0.5;
    else gl_FragDepth = gl_FragCoord.z;
}
"""


@functools.lru_cache(maxsize=1)
def _context():
    moderngl = require("moderngl", feature="the OpenGL reference renderer", extra="bench")
    return moderngl, moderngl.create_context(standalone=True, backend="egl")


def available():
    """(True, renderer name) when llvmpipe can be used here, else (False, the reason)."""
    try:
        _, ctx = _context()
    except MissingDependencyError as exc:
        return False, str(exc)
    except Exception as exc:  # no EGL, no Mesa driver: say what failed
        return False, f"moderngl could not create an EGL context: {exc}"
    return True, ctx.info["GL_RENDERER"]


def _light_uniforms(lights):
    n = len(lights)
    if n > MAX_LIGHTS:
        raise ValueError(f"the GL reference supports at most {MAX_LIGHTS} lights")
    u = {k: np.zeros((MAX_LIGHTS, d), np.float32) for k, d in
         (("u_pos", 3), ("u_dir", 3), ("u_color", 3), ("u_fparam", 4), ("u_spot", 3))}
    kind = np.zeros(MAX_LIGHTS, np.int32)
    falloff = np.zeros(MAX_LIGHTS, np.int32)
    for i, light in enumerate(lights):
        u["u_color"][i] = light.color
        fo = getattr(light, "falloff", None)
        if isinstance(fo, Smooth):
            falloff[i] = 1
            u["u_fparam"][i] = (1.0, -1.0, -1.0, fo.r_max)
        elif isinstance(fo, InverseSquare):
            u["u_fparam"][i] = (fo.r0, -1.0 if fo.epsilon is None else fo.epsilon,
                                -1.0 if fo.r_min is None else fo.r_min, -1.0 if fo.r_max is None else fo.r_max)
        if isinstance(light, DirectionalLight):
            kind[i] = 0
            u["u_dir"][i] = light.direction
        elif isinstance(light, SpotLight):
            kind[i] = 2
            u["u_pos"][i], u["u_dir"][i] = light.position, light.direction
            u["u_spot"][i] = (np.cos(np.radians(light.umbra_deg)), np.cos(np.radians(light.penumbra_deg)),
                              1.0 if light.profile == "threejs" else 0.0)
        elif isinstance(light, PointLight):
            kind[i] = 1
            u["u_pos"][i] = light.position
        elif isinstance(light, CapsuleLight):
            kind[i] = 3
            u["u_pos"][i], u["u_dir"][i] = light.a, light.b
    return n, kind, falloff, u


class GLScene:
    """One mesh uploaded once; :meth:`draw` renders it (and can be timed on its own)."""

    def __init__(self, vertices, faces, *, view, projection, lights, material, width, height,
                 shading="pixel", model=None, normals=None, background=(0, 0, 0), cull_backfaces=False,
                 depth="standard", zero_to_one=False, far=None, shaders=None):
        """``shaders``: (vertex, fragment) GLSL sources to use instead of this module's, e.g.
        the reference shaders (point lights only)."""
        from animkit.math import mesh, xform

        moderngl, ctx = _context()
        self.ctx, self.moderngl = ctx, moderngl
        self.width, self.height = int(width), int(height)
        v = np.asarray(vertices, np.float32)
        f = np.asarray(faces, np.int64)
        model = np.eye(4) if model is None else np.asarray(model, np.float64)
        projection = np.asarray(projection, np.float64)
        if zero_to_one:
            projection = np.diag([1.0, 1.0, 2.0, 1.0]) @ projection - np.outer([0, 0, 1.0, 0], projection[3])
        mvp = projection @ np.asarray(view, np.float64) @ model
        nmat = xform.normal_matrix(model)
        if shading == "flat":
            fn = mesh.face_normals(v.astype(np.float64), f)
            pos = v[f.reshape(-1)]
            nrm = np.repeat(fn, 3, axis=0).astype(np.float32)
            index = None
        else:
            nrm = (mesh.vertex_normals(v.astype(np.float64), f) if normals is None
                   else np.asarray(normals, np.float64)).astype(np.float32)
            pos, index = v, f.astype(np.int32)
        vs, fs = (_VERT_GOURAUD, _FRAG_GOURAUD) if shading == "vertex" else (_VERT_PIXEL, _FRAG_PIXEL)
        if shaders is not None:
            vs, fs = shaders
        self.prog = ctx.program(vertex_shader=vs, fragment_shader=fs)
        n, kind, falloff, u = _light_uniforms(lights)
        uniforms = {
            "u_mvp": mvp.astype(np.float32).T, "u_model": model.astype(np.float32).T,
            "u_normal_matrix": nmat.astype(np.float32).T, "u_num_lights": n, "u_kind": kind,
            "u_falloff": falloff, "u_eye": np.linalg.inv(np.asarray(view, np.float64))[:3, 3],
            "u_surface": np.asarray(material.surface_color, np.float32),
            "u_shading_model": 0 if material.model == "gooch" else 1,
            "u_logfc": 2.0 / np.log2(far + 1.0) if depth == "log" else 0.0, **u,
        }
        # The uniforms of the reference shaders in ../shared/data/render/shaders (point lights
        # with the windowed ε inverse square), so they can be drawn through this class too.
        points = [light for light in lights if isinstance(light, PointLight)]
        ref = {"u_light_pos": np.zeros((4, 3)), "u_light_color": np.zeros((4, 3)), "u_light_rmax": np.ones(4)}
        for i, light in enumerate(points[:4]):
            ref["u_light_pos"][i], ref["u_light_color"][i] = light.position, light.color
            ref["u_light_rmax"][i] = light.falloff.range
        if points:
            ref["u_r0"] = getattr(points[0].falloff, "r0", 1.0)
            ref["u_eps"] = getattr(points[0].falloff, "epsilon", None) or 0.0
        uniforms.update(ref)
        for name, value in uniforms.items():
            if name in self.prog:
                arr = np.asarray(value)
                self.prog[name].write(arr.astype(np.int32 if arr.dtype.kind in "iu" else np.float32).tobytes())
        vbo = ctx.buffer(np.hstack([pos, nrm]).astype(np.float32).tobytes())
        ibo = None if index is None else ctx.buffer(index.tobytes())
        self.vao = ctx.vertex_array(self.prog, [(vbo, "3f 3f", "in_pos", "in_nrm")], index_buffer=ibo)
        self.fbo = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer((self.width, self.height), 4, dtype="f4"),
                               ctx.renderbuffer((self.width, self.height), 1, dtype="f4")],
            depth_attachment=ctx.depth_renderbuffer((self.width, self.height)))
        self.background = tuple(float(c) for c in background)
        self.cull = cull_backfaces
        self.depth = depth

    def draw(self):
        ctx, mgl = self.ctx, self.moderngl
        self.fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        ctx.enable(mgl.DEPTH_TEST)
        if self.cull:
            ctx.enable(mgl.CULL_FACE)
            ctx.front_face = "ccw"
            ctx.cull_face = "back"
        else:
            ctx.disable(mgl.CULL_FACE)
        ctx.depth_func = ">" if self.depth == "reversed" else "<"
        self.fbo.clear(*self.background, 0.0, depth=0.0 if self.depth == "reversed" else 1.0)
        self.vao.render(mgl.TRIANGLES)
        ctx.finish()

    def read(self):
        """(color (H, W, 3) float32, triangle (H, W) int32 with −1 for background), row 0 top."""
        raw = np.frombuffer(self.fbo.read(components=4, attachment=0, dtype="f4"), np.float32)
        color = raw.reshape(self.height, self.width, 4)[::-1, :, :3].copy()
        prim = np.frombuffer(self.fbo.read(components=1, attachment=1, dtype="f4"), np.float32)
        # Shaders without the primitive output (the reference ones) leave it undefined: −1.
        prim = np.where(np.isfinite(prim), prim, 0).reshape(self.height, self.width)[::-1].astype(np.int64) - 1
        return color, prim.astype(np.int32)
