// Entry point: hash routes #/subjects and #/subjects/{id}; the token lives in sessionStorage.
import { showAlerts } from "./alerts.js";
import { clearToken, getToken } from "./api.js";
import { configureDefaults } from "./charts.js";
import { el } from "./dom.js";
import { showLogin } from "./login.js";
import { showSubject } from "./subject.js";
import { showSubjects } from "./subjects.js";

const main = document.getElementById("main");
const nav = document.getElementById("nav");
let notice = null;
let firstRender = true;

function destroyCharts() {
  for (const chart of Object.values(window.Chart?.instances ?? {})) chart.destroy();
}

async function route() {
  const hash = location.hash.startsWith("#/") ? location.hash : "#/subjects";
  destroyCharts();
  nav.hidden = !getToken();
  main.setAttribute("aria-busy", "true");
  try {
    if (!getToken()) {
      document.title = "Sign in · bodycomp";
      showLogin(main, {
        notice,
        onSignedIn: () => {
          notice = null;
          if (location.hash === "#/subjects") route();
          else location.hash = "#/subjects";
        },
      });
      return;
    }
    const match = hash.match(/^#\/subjects\/([0-9a-fA-F-]{36})$/);
    if (match) {
      await showSubject(main, match[1]);
    } else if (hash === "#/alerts") {
      document.title = "Alerts · bodycomp";
      await showAlerts(main);
    } else {
      document.title = "Subjects · bodycomp";
      await showSubjects(main);
    }
    const heading = main.querySelector("h1");
    if (!firstRender && heading) {
      heading.tabIndex = -1;
      heading.focus();
    }
  } catch (error) {
    if (!getToken()) return; // auth-lost already re-routed
    main.replaceChildren(
      el("h1", { tabIndex: -1 }, "Something went wrong"),
      el("p", { className: "form-error", role: "alert" }, error.message),
      el("p", {}, el("a", { href: "#/subjects" }, "Back to the subjects")),
    );
  } finally {
    main.removeAttribute("aria-busy");
    main.dataset.route = hash;
    firstRender = false;
  }
}

window.addEventListener("hashchange", () => {
  if (location.hash.startsWith("#/")) route();
});
window.addEventListener("auth-lost", () => {
  clearToken();
  notice = "The API refused the token (expired or revoked): sign in again.";
  route();
});
document.getElementById("logout").addEventListener("click", () => {
  clearToken();
  notice = "Signed out.";
  route();
});
document.querySelector("[data-skip]").addEventListener("click", (event) => {
  event.preventDefault();
  main.focus();
});

configureDefaults();
route();
