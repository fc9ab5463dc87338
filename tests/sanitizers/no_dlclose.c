/* Preloaded by tools/sanitize.sh into every process of a sanitizer run:
 * dlclose does nothing, so plugins that third-party libraries load and unload
 * (Mesa's EGL/Gallium drivers, OpenCV's videoio plugins) stay mapped and
 * LeakSanitizer can name them in a report (an unloaded library's frames show
 * as "<unknown module>" and no suppression can match them). Libraries are
 * then never unloaded, which changes nothing a test checks. */
int dlclose(void* handle) {
  (void)handle;
  return 0;
}
