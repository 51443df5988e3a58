// The dashboard's 3D view: the robot's URDF drawn with three.js and urdf-loader (vendored
// in vendor/), moving with joint_states. A blue ghost shows the commanded pose while a
// goal runs (the controller's controller_state), an orange one the planner's last goal.
// It speaks the bridge's rosbridge protocol on its own connection, renders only when
// something changed, and at most 30 frames per second (10 without a GPU).
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import URDFLoader from "/web/vendor/urdf-loader/URDFLoader.js";

let FPS = 30;  // 10 when the browser renders in software (no GPU): see below
const GHOST_HOLD_MS = 500;  // the ghost hides this long after the last controller_state
const robot = document.getElementById("robot").textContent;
const canvas = document.getElementById("view");
const note = document.getElementById("view-note");
const controller = canvas.dataset.controller || "arm_controller";
// what the tests (and a curious user) can read: window.plemView
const state = window.plemView = {loaded: false, meshes: 0, meshErrors: 0, frames: 0,
                                 jointUpdates: 0, ghost: false, goal: false, error: null};

// A browser without a GPU (SwiftShader, llvmpipe) renders on the CPU; on a robot PC that
// would compete with the robot, so it draws at most 10 frames a second, without
// antialiasing (multisampling in software costs more than the rest of the frame).
function rendererName() {
  const gl = document.createElement("canvas").getContext("webgl2");
  const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
  const name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
  gl?.getExtension("WEBGL_lose_context")?.loseContext();
  return name;
}
// ?view=0 leaves the 3D view out (the rest of the dashboard as before)
const off = new URLSearchParams(location.search).get("view") === "0";
state.renderer = off ? "" : rendererName();
const software = /swiftshader|llvmpipe|software/i.test(state.renderer);
if (software) {
  FPS = 10;
  note.textContent = "(software rendering: at most 10 frames/s)";
}
state.fps = FPS;
let renderer;
try {
  renderer = off ? null : new THREE.WebGLRenderer({canvas, antialias: !software,
                                                   preserveDrawingBuffer: true});
  if (off) note.textContent = "(off: ?view=0)";
} catch (e) {
  state.error = "no WebGL";
  note.textContent = "The 3D view needs WebGL, which this browser does not offer.";
}

if (renderer) {
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf6f7f9);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
  camera.up.set(0, 0, 1);  // ROS: z up
  camera.position.set(1.6, -1.6, 1.2);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x888888, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  sun.position.set(2, -1, 3);
  scene.add(sun);
  const grid = new THREE.GridHelper(2, 20, 0xaaaaaa, 0xdddddd);
  grid.rotation.x = Math.PI / 2;  // in the xy plane
  scene.add(grid);
  const controls = new OrbitControls(camera, canvas);
  controls.target.set(0, 0, 0.4);

  let dirty = true, last = 0;
  const redraw = () => { dirty = true; };
  controls.addEventListener("change", redraw);
  function resize() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== w || canvas.height !== h) {
      renderer.setSize(w, h, false);
      camera.aspect = w / h;
      camera.updateProjectionMatrix();
      redraw();
    }
  }
  function frame(now) {
    requestAnimationFrame(frame);
    if (!dirty || now - last < 1000 / FPS - 1) return;
    resize();
    controls.update();
    renderer.render(scene, camera);
    dirty = false; last = now; state.frames++;
  }
  requestAnimationFrame(frame);
  new ResizeObserver(resize).observe(canvas);

  const manager = new THREE.LoadingManager();
  // file:// URIs come from the bridge too (it serves only the meshes the URDF names)
  manager.setURLModifier((url) => url.startsWith("file://") ? "/mesh/file" + url.slice(7) : url);
  const models = state.models = {};  // actual, ghost, goal
  state.redraw = redraw;
  // the ghosts take their colour once their meshes are in (primitives are there at once)
  const recolour = () => {
    if (models.ghost) { tint(models.ghost, 0x3b82f6, 0.35); tint(models.goal, 0xf59e0b, 0.35); }
  };
  manager.onLoad = () => { recolour(); state.loaded = true; frameRobot(); redraw(); };
  manager.onError = () => { state.meshErrors++; };

  function tint(model, color, opacity) {
    model.traverse((o) => {
      if (o.isMesh) {
        o.material = new THREE.MeshStandardMaterial({color, transparent: true, opacity,
                                                     depthWrite: false});
      }
    });
  }
  function frameRobot() {
    const box = new THREE.Box3().setFromObject(models.actual);
    if (box.isEmpty()) return;
    const centre = box.getCenter(new THREE.Vector3());
    const size = Math.max(...box.getSize(new THREE.Vector3()).toArray(), 0.2);
    controls.target.copy(centre);
    camera.position.copy(centre).add(new THREE.Vector3(1.1, -1.1, 0.75).multiplyScalar(size));
    camera.near = size / 100; camera.far = size * 100;
    camera.updateProjectionMatrix();
    controls.update();
  }
  function load(urdf) {
    for (const m of Object.values(models)) scene.remove(m);
    state.loaded = false;
    const make = () => {
      const loader = new URDFLoader(manager);
      loader.packages = (pkg) => `/mesh/package/${pkg}`;
      const base = loader.defaultMeshLoader.bind(loader);
      loader.loadMeshCb = (path, mgr, material, done) => base(path, mgr, material, (obj, err) => {
        if (err) state.meshErrors++; else state.meshes++;
        done(obj, err);
        redraw();
      });
      return loader.parse(urdf);
    };
    models.actual = make();
    models.ghost = make();
    models.goal = make();
    models.ghost.visible = models.goal.visible = false;
    for (const m of Object.values(models)) scene.add(m);
    recolour();
    if (!Object.keys(models.actual.links).length) state.error = "no links";
    frameRobot();
    // a URDF of primitives only loads nothing through the manager: it is complete now
    setTimeout(() => { if (!state.meshes && !state.meshErrors) state.loaded = true; redraw(); }, 0);
  }
  function setJoints(model, names, positions) {
    if (!model) return;
    names.forEach((name, i) => { if (model.joints[name]) model.setJointValue(name, positions[i]); });
    redraw();
  }

  let ghostTimer = null, ws;
  const handlers = {
    "/robot_description": (msg) => load(msg.data),
    [`/${robot}/joint_states`]: (msg) => {
      setJoints(models.actual, msg.name, msg.position);
      state.jointUpdates++;
    },
    [`/${robot}/${controller}/controller_state`]: (msg) => {
      if (!models.ghost) return;
      models.ghost.visible = state.ghost = true;
      setJoints(models.ghost, msg.joint_names, msg.reference.positions);
      clearTimeout(ghostTimer);
      ghostTimer = setTimeout(() => { models.ghost.visible = state.ghost = false; redraw(); },
                              GHOST_HOLD_MS);
    },
    [`/${robot}/planner/goal`]: (msg) => {
      if (!models.goal) return;
      models.goal.visible = state.goal = true;
      setJoints(models.goal, msg.name, msg.position);
    },
  };
  function connect() {
    ws = new WebSocket(`ws://${location.host}/`);
    ws.onopen = () => {
      for (const topic in handlers) {
        ws.send(JSON.stringify({op: "subscribe", topic, throttle_rate: Math.round(1000 / FPS)}));
      }
    };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.op === "publish" && handlers[m.topic]) handlers[m.topic](m.msg);
    };
    ws.onclose = () => setTimeout(connect, 1000);
  }
  connect();
}
