// Runs the Khronos glTF validator (npm gltf-validator) on one .glb or .gltf; prints its report;
// exits 1 on any error. Usage: node gltf_validate.js FILE (with NODE_PATH at the module's folder).
const validator = require('gltf-validator');
const fs = require('fs');
const path = require('path');
const file = process.argv[2];
const external = (uri) =>
  new Promise((resolve, reject) => {
    try {
      resolve(new Uint8Array(fs.readFileSync(path.join(path.dirname(file), decodeURIComponent(uri)))));
    } catch (e) {
      reject(e.toString());
    }
  });
validator
  .validateBytes(new Uint8Array(fs.readFileSync(file)), { uri: file, externalResourceFunction: external })
  .then((report) => {
    console.log(JSON.stringify(report.issues));
    process.exit(report.issues.numErrors > 0 ? 1 : 0);
  })
  .catch((e) => {
    console.error(e);
    process.exit(2);
  });
