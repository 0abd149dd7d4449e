// Sign in by pasting a token; it is checked against the API before it is kept.
import { ApiError, api, setToken } from "./api.js";
import { fromTemplate, slot } from "./dom.js";
import { busy, clearErrors, setFieldError, showProblem } from "./forms.js";

export function showLogin(main, { notice, onSignedIn }) {
  main.replaceChildren(fromTemplate("tpl-login"));
  const form = main.querySelector("#login-form");
  const input = form.elements.namedItem("token");
  if (notice) {
    const box = slot(main, "notice");
    box.textContent = notice;
    box.hidden = false;
  }
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors(form);
    const token = input.value.trim();
    if (!token) {
      setFieldError(input, "Paste a token first.");
      input.focus();
      return;
    }
    await busy(form, async () => {
      try {
        await api("/v1/subjects?limit=1", { token });
      } catch (error) {
        if (!(error instanceof ApiError)) throw error;
        if (error.status === 401) setFieldError(input, `The API refused this token: ${error.message}`);
        else if (error.status === 403) setFieldError(input, "This token is not a clinician's; the dashboard needs a clinician token.");
        else showProblem(form, error);
        input.focus();
        return;
      }
      setToken(token);
      onSignedIn();
    });
  });
  input.focus();
}
