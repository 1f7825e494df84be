package mpcclient

import (
	"bufio"
	"bytes"
	"encoding/hex"
	"encoding/json"
	"errors"
	"math"
	"os"
	"path/filepath"
	"regexp"
	"strings"
	"testing"
)

// protocolDoc is the specification the vectors are read from, so that the
// document and this code cannot drift apart.
var protocolDoc = filepath.Join("..", "..", "docs", "PROTOCOL.md")

var vectorMark = regexp.MustCompile(`^<!-- vector: ([A-Za-z0-9_-]+) -->\s*$`)
var hexLine = regexp.MustCompile(`^([0-9a-fA-F]{4}):((?: [0-9a-fA-F]{2})+)\s*$`)

// loadVectors parses every "<!-- vector: NAME -->" block: the ```text fence
// that follows it, lines "OFFS: hh hh ...", offsets checked.
func loadVectors(t *testing.T) map[string][]byte {
	t.Helper()
	f, err := os.Open(protocolDoc)
	if err != nil {
		t.Fatalf("open %s: %v", protocolDoc, err)
	}
	defer f.Close()
	out := map[string][]byte{}
	sc := bufio.NewScanner(f)
	name, state := "", 0 // 0 outside, 1 after the mark, 2 inside the fence
	var cur []byte
	for line := 1; sc.Scan(); line++ {
		s := sc.Text()
		switch state {
		case 0:
			if m := vectorMark.FindStringSubmatch(s); m != nil {
				name, state, cur = m[1], 1, nil
				if _, dup := out[name]; dup {
					t.Fatalf("line %d: vector %q defined twice", line, name)
				}
			}
		case 1:
			if strings.TrimSpace(s) == "" {
				continue
			}
			if !strings.HasPrefix(s, "```") {
				t.Fatalf("line %d: vector %q: expected a code fence, got %q", line, name, s)
			}
			state = 2
		case 2:
			if strings.HasPrefix(s, "```") {
				out[name] = cur
				state = 0
				continue
			}
			m := hexLine.FindStringSubmatch(s)
			if m == nil {
				t.Fatalf("line %d: vector %q: bad hex line %q", line, name, s)
			}
			off, _ := hex.DecodeString(m[1])
			if want := len(cur); int(off[0])<<8|int(off[1]) != want {
				t.Fatalf("line %d: vector %q: offset %s, expected %04x", line, name, m[1], want)
			}
			b, err := hex.DecodeString(strings.ReplaceAll(m[2], " ", ""))
			if err != nil {
				t.Fatalf("line %d: %v", line, err)
			}
			cur = append(cur, b...)
		}
	}
	if err := sc.Err(); err != nil {
		t.Fatal(err)
	}
	if state != 0 {
		t.Fatalf("vector %q not closed", name)
	}
	return out
}

func vector(t *testing.T, vs map[string][]byte, name string) []byte {
	t.Helper()
	v, ok := vs[name]
	if !ok {
		t.Fatalf("vector %q not in %s", name, protocolDoc)
	}
	return v
}

func TestVectorsPresent(t *testing.T) {
	vs := loadVectors(t)
	for _, n := range []string{"ping", "pong", "solve-request", "solve-reply", "solve-request-wrong-count",
		"error-reply", "error-reply-version"} {
		vector(t, vs, n)
	}
}

func TestEncodePing(t *testing.T) {
	want := vector(t, loadVectors(t), "ping")
	if got := EncodePing(42); !bytes.Equal(got, want) {
		t.Fatalf("ping\n got % x\nwant % x", got, want)
	}
}

func TestDecodePong(t *testing.T) {
	p, err := DecodePong(vector(t, loadVectors(t), "pong"))
	if err != nil {
		t.Fatal(err)
	}
	want := Pong{Name: "fake", Np: 3, Nz: 4, Ny: 1, Nu: 2, RequestID: 42}
	if *p != want {
		t.Fatalf("pong %+v, want %+v", *p, want)
	}
}

func TestEncodeSolveRequest(t *testing.T) {
	vs := loadVectors(t)
	pen := 100.0
	got, err := EncodeSolve(Request{Parameter: []float64{1, -2, 0.5}, InitialGuess: []float64{0, 0, 0, 0},
		InitialPenalty: &pen}, 7)
	if err != nil {
		t.Fatal(err)
	}
	if want := vector(t, vs, "solve-request"); !bytes.Equal(got, want) {
		t.Fatalf("solve request\n got % x\nwant % x", got, want)
	}
	got, err = EncodeSolve(Request{Parameter: []float64{1, 2}}, 9)
	if err != nil {
		t.Fatal(err)
	}
	if want := vector(t, vs, "solve-request-wrong-count"); !bytes.Equal(got, want) {
		t.Fatalf("wrong-count request\n got % x\nwant % x", got, want)
	}
}

func TestDecodeSolveReply(t *testing.T) {
	r, err := DecodeSolveReply(vector(t, loadVectors(t), "solve-reply"))
	if err != nil {
		t.Fatal(err)
	}
	if r.RequestID != 7 || r.Status != 0 || r.ExitStatus != "Converged" || r.NumOuterIterations != 1 ||
		r.NumInnerIterations != 3 || r.Nu != 2 {
		t.Fatalf("header fields %+v", *r)
	}
	if r.LastProblemNormFpr != 1e-6 || r.DeltaYNormOverC != 0 || r.F2Norm != 0 || r.Cost != 6.25 ||
		r.Penalty != 100 || r.SolveTimeMs != 0.25 {
		t.Fatalf("statistics %+v", *r)
	}
	wantZ := []float64{1, -2, 0.5, -1}
	if len(r.Solution) != 4 || len(r.LagrangeMultipliers) != 1 || r.LagrangeMultipliers[0] != 0.5 {
		t.Fatalf("arrays %v %v", r.Solution, r.LagrangeMultipliers)
	}
	for i, v := range wantZ {
		if math.Float64bits(r.Solution[i]) != math.Float64bits(v) {
			t.Fatalf("solution[%d] = %v, want %v", i, r.Solution[i], v)
		}
	}
	if u0 := r.U0(); len(u0) != 2 || u0[0] != 1 || u0[1] != -2 {
		t.Fatalf("u0 %v", u0)
	}
	if r.Stationarity != 0.0625 || r.Complementarity != 0.125 {
		t.Fatalf("stationarity %v, complementarity %v", r.Stationarity, r.Complementarity)
	}
	if !r.ConstraintsMet || r.MaxViolation != 0 || len(r.GroupViolations) != 1 || r.GroupViolations["0"] != 0 {
		t.Fatalf("violation trailer: met %v max %v groups %v", r.ConstraintsMet, r.MaxViolation, r.GroupViolations)
	}
}

func TestDecodeErrorReplies(t *testing.T) {
	vs := loadVectors(t)
	cases := []struct {
		name string
		id   uint32
		code int
		msg  string
	}{
		{"error-reply", 9, CodeParameters, "wrong number of parameters: provided 2, expected 3"},
		{"error-reply-version", 5, CodeUnsupportedVersion, "unsupported protocol version 2 (this server speaks 1)"},
	}
	for _, c := range cases {
		_, err := DecodeSolveReply(vector(t, vs, c.name))
		var se *ServerError
		if !errors.As(err, &se) {
			t.Fatalf("%s: expected a *ServerError, got %v", c.name, err)
		}
		if se.Code != c.code || se.Message != c.msg || se.RequestID != c.id {
			t.Fatalf("%s: got %+v", c.name, *se)
		}
		// the same through the pong decoder (an error may answer a ping)
		if _, err := DecodePong(vector(t, vs, c.name)); !errors.As(err, &se) || se.Code != c.code {
			t.Fatalf("%s via DecodePong: %v", c.name, err)
		}
	}
}

func TestDecodeRejectsMalformed(t *testing.T) {
	vs := loadVectors(t)
	reply := vector(t, vs, "solve-reply")
	bad := [][]byte{
		nil,
		reply[:15],
		reply[:len(reply)-1],
		append(append([]byte{}, reply...), 0),
		append([]byte("MPC2"), reply[4:]...),
	}
	for i, b := range bad {
		if _, err := DecodeSolveReply(b); !errors.Is(err, ErrMalformed) {
			t.Fatalf("case %d: expected ErrMalformed, got %v", i, err)
		}
	}
	pong := vector(t, vs, "pong")
	if _, err := DecodePong(pong[:len(pong)-1]); !errors.Is(err, ErrMalformed) {
		t.Fatalf("short pong: %v", err)
	}
	if _, err := DecodePong(reply); !errors.Is(err, ErrMalformed) {
		t.Fatalf("solve reply as pong: %v", err)
	}
}

// A reply with a NaN or an Inf anywhere is refused with ErrNotFinite naming the field.
func TestDecodeRefusesNonFinite(t *testing.T) {
	reply := vector(t, loadVectors(t), "solve-reply")
	nz, ny := int(le.Uint32(reply[28:])), int(le.Uint32(reply[32:]))
	tr := ReplyFixedBytes + 8*(nz+ny)
	for _, c := range []struct {
		off  int
		v    float64
		name string
	}{{64, math.Inf(1), "cost"}, {ReplyFixedBytes + 8, math.NaN(), "solution[1]"},
		{ReplyFixedBytes + 8*nz, math.Inf(-1), "lagrange_multipliers[0]"}, {tr + 8, math.NaN(), "max_violation"},
		{tr + 16, math.NaN(), "stationarity"}, {tr + TrailerFixedBytes, math.Inf(1), "group_violations[0]"}} {
		b := append([]byte{}, reply...)
		le.PutUint64(b[c.off:], math.Float64bits(c.v))
		_, err := DecodeSolveReply(b)
		if !errors.Is(err, ErrNotFinite) || !strings.Contains(err.Error(), c.name) {
			t.Fatalf("%s: expected ErrNotFinite naming it, got %v", c.name, err)
		}
	}
	if _, err := DecodeSolveReply(reply); err != nil {
		t.Fatal(err)
	}
}

// NaN and Infinity tokens and numbers beyond the double range in a JSON reply are ErrNotFinite.
func TestJSONNonFiniteTokens(t *testing.T) {
	for _, text := range []string{`{"cost":NaN}`, `{"cost":Infinity}`, `{"cost":-Infinity}`, `{"solution":[1,NaN]}`} {
		var m map[string]any
		err := json.Unmarshal([]byte(text), &m)
		if !errors.Is(jsonError([]byte(text), err), ErrNotFinite) {
			t.Fatalf("%s: %v", text, jsonError([]byte(text), err))
		}
	}
	var r Result
	err := json.Unmarshal([]byte(`{"cost":1e999}`), &r)
	if !errors.Is(jsonError(nil, err), ErrNotFinite) {
		t.Fatalf("1e999: %v", jsonError(nil, err))
	}
	var m map[string]any
	err = json.Unmarshal([]byte(`{"cost":Nope}`), &m)
	if e := jsonError([]byte(`{"cost":Nope}`), err); !errors.Is(e, ErrMalformed) {
		t.Fatalf("Nope: %v", e)
	}
}
