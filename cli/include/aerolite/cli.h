// The command line of every AeroLite tool: CLI11 (Debian libcli11-dev) set up the same way for all.
//   CLI::App app{"what the tool does", "aerolite-foo"};
//   aerolite::cli::setup(app);                  // -h/--help, --version, the help layout and footer
//   app.add_option("--weights", weights, "...")->required();
//   if (auto rc = aerolite::cli::parse(app, argc, argv)) return *rc;   // --help/--version: 0, usage error: 2
// Usage errors print one line naming the option ("aerolite-foo: --imgsz: missing value", "aerolite-foo: The
// following argument was not expected: --imgz") and where the help is; checks made after parsing report
// through usage_error().
// Header only (CLI11 is too): the tools link the target aerolite_cli, which adds nothing but the
// version string (aerolite/version.h) to a binary.
#pragma once

#include <CLI/CLI.hpp>

#include <algorithm>
#include <iostream>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "aerolite/version.h"

namespace aerolite::cli {

// "aerolite-foo 0.1.0 (commit 99455b7c1a2f)": what --version prints.
inline std::string version_line(const std::string& tool) {
  return tool + " " + version() + " (commit " + commit() + ")";
}

// The help layout of every tool: per option its value's name, default, REQUIRED and "..." (repeatable) next to
// the name (not CLI11's Needs:/Excludes: lists: the description says what goes together), and the
// description reflowed to kWidth columns.
class Formatter : public CLI::Formatter {
 public:
  static constexpr std::size_t kWidth = 100, kColumn = 34;
  Formatter() { column_width(kColumn); }
  std::string make_option_opts(const CLI::Option* opt) const override {
    std::string out;
    if (!opt->get_option_text().empty()) return " " + opt->get_option_text();
    if (opt->get_type_size() == 0) return out;
    if (!opt->get_type_name().empty()) out += " " + get_label(opt->get_type_name());
    if (!opt->get_default_str().empty() && opt->get_default_str() != "[]") out += "=" + opt->get_default_str();
    if (opt->get_expected_max() == CLI::detail::expected_max_vector_size || opt->get_multi_option_policy() == CLI::MultiOptionPolicy::TakeAll)
      out += " ...";
    if (opt->get_required()) out += " " + get_label("REQUIRED");
    return out;
  }
  std::string make_option_desc(const CLI::Option* opt) const override {
    std::string out, line;
    std::istringstream words(opt->get_description());
    for (std::string w; words >> w;) {
      if (!line.empty() && line.size() + 1 + w.size() > kWidth - kColumn) out += line + "\n", line.clear();
      line += (line.empty() ? "" : " ") + w;
    }
    return out + line;
  }
};

// The shared layout: -h/--help, --version, options' defaults shown in the help, the last of a repeated
// option's values, one column width, and
// a footer with the exit status convention (plus `footer`, a tool's own notes). Call it before adding
// subcommands: they inherit the option defaults and the formatter.
inline void setup(CLI::App& app, const std::string& footer = "") {
  app.set_version_flag("--version", version_line(app.get_name()), "Print the version and commit, then exit");
  // An option given twice takes the last value, as the hand-rolled parsers did (scripts append overrides);
  // a repeatable option says multi_option_policy(TakeAll).
  app.option_defaults()->always_capture_default()->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
  app.formatter(std::make_shared<Formatter>());
  app.footer((footer.empty() ? "" : footer + "\n\n") + "Exit status: 0 success, 1 runtime error, 2 usage error. " +
             version_line("AeroLite") + "; docs: README.md, docs/.");
}

// --options FILE: the tool's options read from a TOML/INI file, one `name = value` per line with the long
// option names without "--" (`set = ["lr0=0.002", "epochs=3"]` for a repeated option). An option also given
// on the command line takes the command line's value. Unknown names are usage errors. (Not --config:
// aerolite-infer and aerolite-info already have --config for the model config.)
inline CLI::Option* add_options_file(CLI::App& app) {
  app.allow_config_extras(CLI::config_extras_mode::error);
  return app.set_config("--options", "", "Read options from a TOML/INI file (name = value, the long option names without --)")
      ->type_name("FILE");
}

// An option whose text value `parse(name, value)` turns into what the tool uses (an enum, a range "A:B", ...);
// a std::invalid_argument it throws is a usage error with its message (which should name the option).
template <class F>
CLI::Option* add_parsed(CLI::App& app, const std::string& name, F parse, const std::string& help) {
  return app.add_option_function<std::string>(
      name,
      [name, parse](const std::string& v) {
        try {
          parse(name, v);
        } catch (const std::invalid_argument& e) {
          throw CLI::ValidationError(e.what());
        }
      },
      help);
}

namespace detail {
// The subcommand being parsed when the error came (for the --help hint): the deepest one seen.
inline const CLI::App* active(const CLI::App& app) {
  for (const CLI::App* sub : app.get_subcommands()) return active(*sub);
  return &app;
}
inline std::string path(const CLI::App* app) {
  std::string p = app->get_name();
  for (const CLI::App* a = app->get_parent(); a; a = a->get_parent()) p = a->get_name() + " " + p;
  return p;
}
}  // namespace detail

// A usage error found after parsing (a value out of range, a missing combination): the message names the
// option; prints it with the help hint to stderr and returns 2, the exit status of usage errors.
inline int usage_error(const CLI::App& app, const std::string& message) {
  const CLI::App* at = detail::active(app);
  std::cerr << app.get_name() << ": " << message << "\nRun '" << detail::path(at) << " --help' for the options.\n";
  return 2;
}

namespace detail {
inline bool starts_with(const std::string& s, const std::string& p) { return s.compare(0, p.size(), p) == 0; }
inline bool ends_with(const std::string& s, const std::string& p) {
  return s.size() >= p.size() && s.compare(s.size() - p.size(), p.size(), p) == 0;
}

// CLI11's message for a usage error, reworded where it would not name the option.
inline std::string message(const CLI::App& app, const CLI::ParseError& e) {
  const std::string msg = e.what();
  // "--width: 1 required INT:INT in [64 - 8192] missing": an option without its value.
  if (dynamic_cast<const CLI::ArgumentMismatch*>(&e) && ends_with(msg, " missing") && msg.find(':') != std::string::npos)
    return msg.substr(0, msg.find(':')) + ": missing value";
  // A missing required option (or subcommand) is found before the unknown options: name those.
  const std::vector<std::string> extra = app.remaining(true);
  if (dynamic_cast<const CLI::RequiredError*>(&e) && !extra.empty())
    return std::string(extra.size() > 1 ? "The following arguments were not expected: " : "The following argument was not expected: ") +
           CLI::detail::join(extra, " ");
  // "INI was not able to parse bogus": an unknown name in the --options file.
  const std::string ini = "INI was not able to parse ";
  if (dynamic_cast<const CLI::ConfigError*>(&e) && starts_with(msg, ini))
    return "--options: unknown option '" + msg.substr(ini.size()) + "' in the file";
  return msg;
}
}  // namespace detail

// Parses the arguments (args: without the program name). nullopt: go on; otherwise the exit status to return:
// 0 after --help / --help-all / --version (printed to stdout), 2 after a usage error (usage_error()).
inline std::optional<int> parse(CLI::App& app, std::vector<std::string> args) {
  std::reverse(args.begin(), args.end());  // CLI11 takes the arguments last first
  if (!app.get_subcommands(std::function<bool(CLI::App*)>()).empty() && !app.get_help_all_ptr())
    app.set_help_all_flag("--help-all", "Print the help of every subcommand too, then exit");
  try {
    app.parse(args);
  } catch (const CLI::Success& e) {  // help or version
    app.exit(e, std::cout, std::cerr);
    return 0;
  } catch (const CLI::ParseError& e) {
    return usage_error(app, detail::message(app, e));
  }
  return std::nullopt;
}

inline std::optional<int> parse(CLI::App& app, int argc, char** argv) {
  return parse(app, std::vector<std::string>(argv + (argc > 0 ? 1 : 0), argv + argc));
}

}  // namespace aerolite::cli
