// ESLint for the console page (web/) and its Node tests (tests/web/): `npx eslint web tests/web`.
// The page is plain ES modules run by the browser as they are; link.worker.js runs in a module worker.
import js from "@eslint/js";
import globals from "globals";

export default [
  {
    ignores: ["node_modules/", ".venv/", "build/", "dist/"],
  },
  js.configs.recommended,
  {
    files: ["web/**/*.js"],
    ignores: ["web/link.worker.js"],
    languageOptions: {
      ecmaVersion: 2022,
      sourceType: "module",
      globals: { ...globals.browser },
    },
  },
  {
    files: ["web/link.worker.js"],
    languageOptions: {
      ecmaVersion: 2022,
      sourceType: "module",
      globals: { ...globals.worker },
    },
  },
  {
    files: ["tests/web/**/*.mjs", "eslint.config.js"],
    languageOptions: {
      ecmaVersion: "latest",
      sourceType: "module",
      globals: { ...globals.node },
    },
  },
];
