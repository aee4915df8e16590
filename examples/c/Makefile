# examples/c: an exported arccm controller, its estimator and the plant, closed in C.
#
#   make                      export the packaged metric (the paper's example) with the
#                             gradient estimator, build, run the spec's 10 s -> closed_loop.csv
#   make T_FINAL=2            a shorter run
#   make METRIC=my.metric.json ESTIMATOR=set-membership
#   make clean
#
# ARCCM is the command that runs arccm (e.g. ARCCM="python -m arccm").
ARCCM ?= arccm
METRIC ?=
ESTIMATOR ?= gradient
T_FINAL ?=
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -pedantic
LDLIBS = -lm

run: closed_loop
	./closed_loop $(T_FINAL) > closed_loop.csv
	@echo "wrote closed_loop.csv"

closed_loop: main.c arccm_controller.c arccm_controller.h
	$(CC) $(CFLAGS) -o $@ main.c arccm_controller.c $(LDLIBS)

arccm_controller.h: arccm_controller.c

# exported again whenever METRIC or ESTIMATOR differ from the last export's (.export holds them)
arccm_controller.c: .export $(METRIC)
	$(ARCCM) export $(METRIC) -o . --estimator $(ESTIMATOR)

.export: FORCE
	@echo '$(METRIC) $(ESTIMATOR)' | cmp -s - $@ || echo '$(METRIC) $(ESTIMATOR)' > $@

clean:
	rm -f closed_loop closed_loop.csv arccm_controller.c arccm_controller.h .export

FORCE:
.PHONY: run clean FORCE
