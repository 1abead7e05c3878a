// Validates glTF/GLB files with the Khronos glTF-Validator and prints one JSON line per file:
// {"path", "errors", "warnings", "infos", "hints", "messages": [{code, severity, pointer, message}]}.
// Usage: node tools/validator/validate.mjs FILE... (exit code 0 even when files have issues; the caller judges).
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const severityNames = ["error", "warning", "info", "hint"];

for (const file of process.argv.slice(2)) {
  const bytes = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 50,
    externalResourceFunction: (uri) =>
      readFile(path.join(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const issues = report.issues;
  console.log(
    JSON.stringify({
      path: file,
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      infos: issues.numInfos,
      hints: issues.numHints,
      messages: issues.messages.map((m) => ({
        code: m.code,
        severity: severityNames[m.severity] ?? String(m.severity),
        pointer: m.pointer ?? "",
        message: m.message,
      })),
    }),
  );
}
