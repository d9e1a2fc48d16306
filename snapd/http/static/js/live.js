// The live connection to the daemon: its server-sent events, and a health poll that notices an
// unreachable daemon or a relay link that went down even when no event says so.
import { eventsUrl, getJson } from "./api.js";

export const EVENT_TYPES = ["round", "positions", "link", "node"];

/**
 * Opens the event stream and starts polling health every `healthIntervalMs`.
 * Callbacks: onEvent(type, data) per event; onStream(open) when the stream opens or fails (on
 * open, reload everything: events may have been missed); onHealth(body | null) per poll (null:
 * the daemon did not answer).
 */
export function connectLive({ onEvent, onStream, onHealth, healthIntervalMs = 3000 }) {
  let source = null;
  let retryTimer = null;

  const open = () => {
    source = new EventSource(eventsUrl);
    source.addEventListener("open", () => onStream(true));
    source.addEventListener("error", () => {
      onStream(false);
      // A dropped stream is often the daemon going away: ask health now rather than at the next tick.
      poll();
      // The browser retries by itself while the stream is CONNECTING; a CLOSED stream (the daemon
      // answered an error status) it gives up on, so reopen it ourselves.
      if (source.readyState === EventSource.CLOSED && retryTimer === null) {
        retryTimer = setTimeout(() => {
          retryTimer = null;
          open();
        }, healthIntervalMs);
      }
    });
    for (const type of EVENT_TYPES) {
      source.addEventListener(type, (event) => {
        let data;
        try {
          data = JSON.parse(event.data);
        } catch {
          console.warn(`snapd: ignored a '${type}' event whose data is not JSON`);
          return;
        }
        onEvent(type, data);
      });
    }
  };

  let polling = false;
  const poll = async () => {
    if (polling) return; // one health request at a time
    polling = true;
    try {
      onHealth(await getJson("health"));
    } catch {
      onHealth(null);
    } finally {
      polling = false;
    }
  };

  open();
  poll();
  setInterval(poll, healthIntervalMs);
}
