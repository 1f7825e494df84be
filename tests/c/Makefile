# C unit tests of the networking runtime: make -C tests/c test
CC ?= cc
R := ../../runtime_c
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -g -O1 -fsanitize=address,undefined -fno-sanitize-recover=all
CPPFLAGS := -I$(R) -I.
OUT ?= ../../build/tests_c
NET := $(R)/json.c $(R)/mpc_protocol.c $(R)/mpc_session.c $(R)/mpc_status.c $(R)/mpc_auth.c

.PHONY: test clean
test: $(OUT)/test_json $(OUT)/test_protocol $(OUT)/test_auth $(OUT)/test_session $(OUT)/fake_server
	$(OUT)/test_json
	$(OUT)/test_auth
	$(OUT)/test_session
	$(OUT)/test_protocol ../../docs/PROTOCOL.md

$(OUT):
	mkdir -p $(OUT)
$(OUT)/test_json: test_json.c $(R)/json.c $(R)/json.h | $(OUT)
	$(CC) $(CFLAGS) $(CPPFLAGS) test_json.c $(R)/json.c -lm -o $@
$(OUT)/test_auth: test_auth.c $(R)/mpc_auth.c $(R)/mpc_auth.h | $(OUT)
	$(CC) $(CFLAGS) $(CPPFLAGS) test_auth.c $(R)/mpc_auth.c -o $@
$(OUT)/test_session: test_session.c fake_solver.c $(NET) | $(OUT)
	$(CC) $(CFLAGS) $(CPPFLAGS) test_session.c fake_solver.c $(NET) -lm -o $@
$(OUT)/test_protocol: test_protocol.c fake_solver.c $(NET) | $(OUT)
	$(CC) $(CFLAGS) $(CPPFLAGS) test_protocol.c fake_solver.c $(NET) -lm -o $@
$(OUT)/fake_server: fake_server_main.c fake_solver.c $(NET) $(R)/mpc_server.c $(R)/mpc_server_cli.c | $(OUT)
	$(CC) $(CFLAGS) $(CPPFLAGS) fake_server_main.c fake_solver.c $(NET) $(R)/mpc_server.c $(R)/mpc_server_cli.c -lm -o $@
clean:
	rm -rf $(OUT)
