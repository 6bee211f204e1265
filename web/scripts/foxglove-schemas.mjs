// The JSON Schemas of the Foxglove well-known messages the recordings and the live bridge
// use, copied from @foxglove/schemas (npm) into the Python package, which ships them:
// `npm run vendor:foxglove`. tests/unit/test_foxglove_messages.py checks the copy is theirs.
import { writeFileSync } from "node:fs";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const schemas = require("@foxglove/schemas/jsonschema");
const version = require("@foxglove/schemas/package.json").version;
const names = ["FrameTransform", "PoseInFrame", "SceneUpdate", "Log"];
const out = { source: `@foxglove/schemas ${version} (MIT)`, schemas: {} };
for (const name of names) {
  out.schemas[`foxglove.${name}`] = schemas[name];
}
writeFileSync(
  new URL("../../service/hd2ctl/recordings/foxglove_schemas.json", import.meta.url),
  JSON.stringify(out, null, 1) + "\n",
);
