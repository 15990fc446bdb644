// What the viewer page uses of three.js, bundled into one ES module by build.sh.
export * from 'three';
export { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
